"""The docs cannot drift: every rendered table and the CLI reference equal their rendering from
``docs/data/`` and the parsers, the pages keep their size limits and their links resolve, and a fresh
``python evaluate.py`` flies exactly the committed paper reproduction."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from impc_gym.controllers.tuned_presets import tuned_presets
from impc_gym.experiments.evaluation.baselines import PROTOCOLS, ROLES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))  # the maintainer tools, not in the package
import docs_data  # noqa: E402
import docs_tables  # noqa: E402
import report  # noqa: E402

README_LINES, README_WIDTH, PAGE_LINES = 150, 100, 250
PAGES = sorted(docs_data.DOCS.rglob("*.md"))
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
BOUND_TOLERANCE = 1e-6
"""How far a fresh reproduction's time-optimal bound may lie from the committed one (relative and
absolute). The bounds are IPOPT optima solved within a wall-time budget (``impc_gym/simulation/bound.py``): the
optimum moves in its last digits from run to run, and which initial guesses are tried depends on the
machine's load, so only the bound's time and success are compared, and not at all when the fresh
solve ran out of its budget (:data:`OUT_OF_TIME`)."""
OUT_OF_TIME = "Maximum_WallTime_Exceeded"
"""IPOPT's status of a solve stopped by its wall-time limit."""


def test_every_rendered_page_and_block_is_the_rendering_of_the_committed_data():
    for page, text in report.rendered().items():
        assert page.read_text(encoding="utf-8") == text, f"{page} is stale: python tools/report.py render"


def test_every_results_file_and_every_table_rendered_from_it_names_its_command():
    data = docs_data.load_data()
    for name, source in docs_data.SOURCES.items():
        assert data[name].get("command", source.command) == source.command, name
    for block in report.BLOCKS:
        command = data[block.data].get("command", docs_data.SOURCES[block.data].command)
        text = block.render(data[block.data])
        assert docs_tables.wrapped(command.split(" && ")[0]) in text, f"{block.page}: block {block.name}"


def test_the_committed_baselines_cover_both_protocols_and_every_tuned_preset():
    data = json.loads(docs_data.SOURCES["baselines"].path.read_text())
    assert set(data["paper_circle"]["flights"]) == set(PROTOCOLS)
    for rows in data["paper_circle"]["flights"].values():
        assert set(rows) == set(ROLES)
    assert set(data["random"]["comparisons"]) == set(PROTOCOLS) and set(data["tuning"]) == set(ROLES)
    assert len({study["flights"] for study in data["tuning"].values()}) == 1  # one budget for all
    for role, baseline in PROTOCOLS["tuned"].items():  # the results are those of the shipped presets
        assert data["tuning"][role]["fields"] == tuned_presets(baseline.family)[baseline.preset]["fields"], role


def test_a_page_without_its_markers_is_an_error_naming_it():
    with pytest.raises(ValueError, match="README.md: needs one <!-- baselines:begin -->"):
        report.replace_block("no markers here", "baselines", "x", docs_data.README)


def test_the_cli_reference_does_not_depend_on_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    assert docs_tables.cli_page() == (docs_data.DOCS / "cli.md").read_text(encoding="utf-8")
    assert docs_tables.cli_evaluate_page() == (docs_data.DOCS / "cli-evaluate.md").read_text(encoding="utf-8")


def test_the_readme_is_a_front_page_and_every_docs_page_stays_short():
    lines = docs_data.README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_LINES, f"README.md: {len(lines)} lines"
    wide = [k + 1 for k, line in enumerate(lines) if len(line) > README_WIDTH]
    assert not wide, f"README.md: lines {wide} are wider than {README_WIDTH} characters"
    for page in PAGES:
        n = len(page.read_text(encoding="utf-8").splitlines())
        assert n <= PAGE_LINES, f"{page}: {n} lines"


@pytest.mark.parametrize("page", [docs_data.README, *PAGES], ids=lambda p: str(p.relative_to(docs_data.ROOT)))
def test_every_relative_link_resolves_to_a_file_of_the_repository(page):
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.exists() and docs_data.ROOT in path.parents, f"{page}: link {target} resolves to no file"


def _differences(new, old, where: str, tolerance: float | None) -> list[str]:
    """Where ``new`` and ``old`` differ (JSON values): exactly, or numbers within a relative and
    absolute ``tolerance``."""
    if isinstance(old, dict) and isinstance(new, dict) and new.keys() == old.keys():
        return [d for key in old for d in _differences(new[key], old[key], f"{where}.{key}", tolerance)]
    if isinstance(old, list) and isinstance(new, list) and len(new) == len(old):
        return [d for k, (a, b) in enumerate(zip(new, old)) for d in _differences(a, b, f"{where}[{k}]", tolerance)]
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (new, old))
    if tolerance is not None and numbers and math.isclose(new, old, rel_tol=tolerance, abs_tol=tolerance):
        return []
    return [] if new == old else [f"{where}: {new!r} != {old!r}"]


def _bound(row: dict) -> dict:
    """What is compared of a time-optimal bound's row (:data:`BOUND_TOLERANCE`)."""
    return {"controller": row["controller"], "flight_time": row["flight_time"], "reached": row["reached"]}


@pytest.mark.slow
def test_a_fresh_paper_reproduction_flies_the_committed_results(tmp_path):
    """``python evaluate.py`` from scratch: every flight (the rows, the sweep, both protocols'
    baselines) equals ``docs/data/paper.json`` exactly, wall times aside; the time-optimal bounds, IPOPT
    optima and not flights, to :data:`BOUND_TOLERANCE`."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(docs_data.ROOT), os.environ.get("PYTHONPATH", "")])}
    started = time.perf_counter()
    run = subprocess.run([sys.executable, str(docs_data.ROOT / "evaluate.py"), "--out", str(tmp_path / "paper"),
                          "--no-progress"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, f"python evaluate.py exited {run.returncode}:\n{run.stderr[-3000:]}"
    print(f"python evaluate.py: {time.perf_counter() - started:.0f} s")
    fresh = report.collect("paper", {"paper": tmp_path / "paper"})
    committed = json.loads(docs_data.SOURCES["paper"].path.read_text())
    assert fresh.keys() == committed.keys() and len(fresh["rows"]) == len(committed["rows"])
    differences = [d for key in committed if key != "rows" for d in _differences(fresh[key], committed[key], key, None)]
    for k, (new, old) in enumerate(zip(fresh["rows"], committed["rows"])):
        where = f"rows[{k}] ({old['preset']} {old['controller']} t_o={old['t_o']})"
        if old["controller"].startswith("bound_"):
            if new["bound"]["status"] == OUT_OF_TIME:  # the machine too busy for the budget: not a result
                warnings.warn(f"{where}: the fresh solve ran out of its wall-time budget; not compared", stacklevel=1)
                continue
            differences += _differences(_bound(new), _bound(old), where, BOUND_TOLERANCE)
        else:
            differences += _differences(new, old, where, None)
    assert not differences, "\n".join(differences)


def test_the_pursuit_landscapes_name_their_qualifying_rows():
    """The sentence under the pursuit landscapes counts every row and names the ones with an oracle
    gain of at least 5 % and a ceiling whose CI lies above 0, and only those."""
    def row(gain_pct, ceiling_lo):
        return {"oracle_gain_pct": gain_pct, "ceilings": {"knn": {"share": {"mean": 0.5, "lo": ceiling_lo, "hi": 0.9}}}}

    summaries = [{"controller_preset": "tuned_impc", "switch_at": None,
                  "table": {"flight_time": row(8.0, 0.1), "iae": row(8.0, -0.1), "itae": None}},
                 {"controller_preset": "nmpc", "switch_at": 1.0, "n_features": 21,
                  "table": {"flight_time": row(3.0, 0.2)}}]
    assert docs_tables.qualifying_rows(summaries) == "**Qualifying rows: 1 of 3**: tuned_impc t = 0 flight_time."
    summaries[0]["table"]["flight_time"] = row(8.0, 0.0)
    assert docs_tables.qualifying_rows(summaries) == "**Qualifying rows: none of 3.**"


def test_the_pursuit_agent_study_says_plainly_whether_t_o_was_learned():
    """The sentences under the pursuit agents' table: a setting that does not qualify says ``t_o`` is
    not learnable there, whatever an agent did; one that qualifies says whether the best
    agent learned it."""
    def stat(mean, lo):
        return {"mean": mean, "lo": lo, "hi": mean + 0.1}

    verdict = {"oracle_gain": stat(0.1, 0.05), "oracle_gain_pct": 4.0,
               "ceilings": {"contextual_knn": stat(0.2, -0.1)}, "qualifies": False, "best_agent": "ppo",
               "best_agent_share": stat(0.1, -0.2), "best_agent_vs_best_fixed": stat(0.01, -0.02),
               "beat_best_fixed": [], "learned": False}
    text = docs_tables.verdict_sentences(verdict, "in pursuit")
    assert "does not qualify" in text and "(4.0 % of the best fixed mean)" in text and "`ppo`" in text
    assert text.endswith("**`t_o` is not learnable in pursuit**: the setting does not qualify, and no agent "
                         "beats the best fixed `t_o` with a CI above 0.")
    verdict.update(beat_best_fixed=["linucb"])
    assert docs_tables.verdict_sentences(verdict, "in pursuit").endswith(
        "**The setting does not qualify by its ceilings, yet `linucb` beat the best fixed `t_o` in pursuit** with a CI "
        "above 0.")
    verdict.update(qualifies=True)
    assert docs_tables.verdict_sentences(verdict, "in pursuit").endswith(
        "**No agent learned `t_o` in pursuit**: its share's CI reaches 0, and `linucb` beat the best fixed `t_o` with a "
        "CI above 0.")
    verdict.update(best_agent_share=stat(0.1, 0.05))
    assert "its share is less than half of the ceiling's" in docs_tables.verdict_sentences(verdict, "in pursuit")
    verdict.update(learned=True)
    assert "**An agent learned `t_o` in pursuit**" in docs_tables.verdict_sentences(verdict, "in pursuit")
