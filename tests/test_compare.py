"""The results comparison finds every changed figure and ignores only the measured times."""

from __future__ import annotations

import json

import pytest
import yaml

from impc_gym.cli.compare import compare, main


def write_results(path, rows, wall_time):
    path.write_text(json.dumps({"rows": rows, "wall_time_s": wall_time, "bound": {"solve_time_s": wall_time}}))
    return path


def test_results_differing_only_in_measured_times_are_identical(tmp_path):
    rows = [{"method": "mpc", "flight_time": 2.75}, {"method": "lqr", "flight_time": None}]
    first = write_results(tmp_path / "a.json", rows, 1.0)
    second = write_results(tmp_path / "b.json", rows, 9.0)
    assert compare(first, second) == []
    assert main([str(first), str(second)]) == 0


def test_a_changed_figure_and_a_missing_row_are_named(tmp_path):
    first = write_results(tmp_path / "a.json", [{"flight_time": 2.75}, {"flight_time": 3.0}], 1.0)
    second = write_results(tmp_path / "b.json", [{"flight_time": 2.76}], 1.0)
    found = compare(first, second)
    assert ".rows: 2 vs 1 items" in found
    assert ".rows[0].flight_time: 2.75 vs 2.76" in found
    assert main([str(first), str(second)]) == 1


def make_run(folder, reward, out):
    (folder / "checkpoint").mkdir(parents=True)
    (folder / "progress.csv").write_text(f"step,reward\n1,{reward}\n")
    (folder / "model.json").write_text(json.dumps({"counts": [1, 2]}))
    (folder / "checkpoint" / "state.json").write_text(json.dumps({"step": 1}))
    (folder / "config.yml").write_text(yaml.safe_dump({"agent": "ucb", "seed": 3, "out": str(out)}))
    return folder


def test_run_folders_compare_rows_model_and_configuration_but_not_their_paths(tmp_path):
    first = make_run(tmp_path / "a", -1.5, tmp_path / "a")
    assert compare(first, make_run(tmp_path / "b", -1.5, tmp_path / "b")) == []
    assert compare(first, make_run(tmp_path / "c", -1.25, tmp_path / "c")) == ["progress.csv: the rows differ"]


def test_a_file_against_a_folder_is_refused(tmp_path):
    with pytest.raises(ValueError, match="two results files or two run folders"):
        compare(write_results(tmp_path / "a.json", [], 0.0), tmp_path)
