"""The paper reproduction (evaluate.py / impc_gym.experiments.evaluation.reproduction) on short runs: files, structure, sanity."""

from __future__ import annotations

import importlib
import json

import pytest

from impc_gym.experiments.evaluation.reproduction import PAPER, PaperSetup, reproduce_paper

FIGURES = ("errors.png", "inputs.png", "paths3d.png", "flight_time_vs_t_o.png")
BOUNDS = ("bound_intercept", "bound_rendezvous")


def _evaluate_module():
    return importlib.import_module("impc_gym.cli.evaluate")


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_rows(data: dict, t_os, sweep_t_os=()) -> dict:
    rows = data["rows"]
    runs = [("lqr", None), ("mpc", None)] + [("impc", float(t)) for t in t_os]
    groups = ("damped", "paper_literal", "nmpc")  # the full-state NMPC's group has no LQR
    expected = [(p, *run) for p in groups for run in runs if not (p == "nmpc" and run[0] == "lqr")]
    expected += [(None, b, None) for b in BOUNDS]
    assert [(r["preset"], r["controller"], r["t_o"]) for r in rows] == expected
    for preset in groups:
        curve = data["sweep"][preset]
        assert curve["t_o"] == [float(t) for t in sweep_t_os]
        assert len(curve["flight_time"]) == len(curve["settling_time"]) == len(curve["iae"]) == len(sweep_t_os)
        assert all(v > 0 for v in curve["iae"])
    for r in rows:
        assert isinstance(r["reached"], bool) and isinstance(r["crashed"], bool)
        assert isinstance(r["solver_failures"], int) and r["solver_failures"] >= 0
        assert (r["flight_time"] is None) == (not r["reached"])
        if r["flight_time"] is not None:
            assert _is_number(r["flight_time"]) and r["flight_time"] > 0
        if r["controller"] in BOUNDS:
            assert r["reached"], r  # the bounds must solve on these scenarios
            continue
        for key in ("total_error", "min_error"):
            assert len(r[key]) == 3 and all(_is_number(v) and v >= 0 for v in r[key])
        assert all(m <= t for m, t in zip(r["min_error"], r["total_error"]))
        assert r["settling_time"] is None or r["settling_time"] >= r["flight_time"]
        assert not r["crashed"]
    by_name = {r["controller"]: r for r in rows if r["preset"] in ("damped", None)}
    intercept, rendezvous = by_name["bound_intercept"]["flight_time"], by_name["bound_rendezvous"]["flight_time"]
    assert intercept <= rendezvous + 1e-9
    for r in rows:
        if r["controller"] not in BOUNDS and r["reached"]:
            assert intercept <= r["flight_time"], r
    assert all(t in [float(t) for t in t_os] for t in data["best_impc_t_o"].values())
    assert _is_number(data["wall_time_s"]) and data["wall_time_s"] > 0
    return by_name


def test_quick_cli_writes_tables_figures_and_json(tmp_path):
    out = tmp_path / "paper"
    assert _evaluate_module().main(["--quick", "--out", str(out), "--no-progress"]) == 0
    data = json.loads((out / "results.json").read_text())
    _check_rows(data, (1.0, 2.4), (1.0, 5.0))
    assert data["scenario"]["duration"] == 3.0
    assert data["scenario"]["target"] == {"kind": "circle", "radius": 5.0, "period": 5.0, "altitude": 0.5,
                                          "center": [0.0, 0.0], "phase": 0.0}
    assert data["paper"] == PAPER
    for name in FIGURES:
        assert (out / name).stat().st_size > 10_000, name
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "results.md").read_text()
    assert "Table I" in md and "Table II" in md
    assert "401.43" in md and "2.75" in md  # the paper's numbers beside ours
    assert md.count("|---|") >= 2


def test_reproduction_bound_below_reached_flights(tmp_path):
    # A point target 2 m away: every controller reaches it within 3 s, so the bound check bites.
    scenario = {"target": {"kind": "point", "position": [2.0, 0.0, 0.0]}, "duration": 3.0}
    data = reproduce_paper(tmp_path, PaperSetup(t_os=(1.0, 2.4), bound_intervals=20, scenario=scenario,
                                                sweep_t_os=(2.0,)), progress=False, figures=False)
    by_name = _check_rows(data, (1.0, 2.4), (2.0,))
    assert by_name["mpc"]["reached"] and by_name["lqr"]["reached"]
    assert json.loads((tmp_path / "results.json").read_text())["rows"] == json.loads(json.dumps(data["rows"]))


def test_best_impc_prefers_flight_time_then_total_error():
    from impc_gym.experiments.evaluation.reproduction import best_impc

    rows = [{"controller": "impc", "t_o": 1.0, "flight_time": None, "total_error": [1, 1, 1]},
            {"controller": "impc", "t_o": 2.0, "flight_time": 2.5, "total_error": [9, 9, 9]},
            {"controller": "impc", "t_o": 5.0, "flight_time": 2.5, "total_error": [8, 9, 9]},
            {"controller": "mpc", "t_o": None, "flight_time": 1.0, "total_error": [0, 0, 0]}]
    assert best_impc(rows)["t_o"] == 5.0
    assert best_impc(rows[:1])["t_o"] == 1.0
    assert best_impc([]) is None


@pytest.mark.parametrize("argv", [["--help"]])
def test_cli_help(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        _evaluate_module().main(argv)
    assert exc.value.code == 0
    assert "--quick" in capsys.readouterr().out
