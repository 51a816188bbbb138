"""The docs cannot drift: every rendered table and the CLI reference equal their rendering from
``docs/data/`` and the parsers, the pages keep their size limits and their links resolve, and a fresh
``python evaluate.py`` flies exactly the committed paper reproduction."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time

import pytest

from impc_gym import report
from impc_gym.baselines import PROTOCOLS, ROLES
from impc_gym.controllers.tuned_presets import tuned_presets

README_LINES, README_WIDTH, PAGE_LINES = 150, 100, 250
PAGES = sorted(report.DOCS.rglob("*.md"))
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def test_every_rendered_page_and_block_is_the_rendering_of_the_committed_data():
    for page, text in report.rendered().items():
        assert page.read_text(encoding="utf-8") == text, f"{page} is stale: python -m impc_gym.report render"


def test_every_results_file_and_every_table_rendered_from_it_names_its_command():
    data = report.load_data()
    for name, source in report.SOURCES.items():
        assert data[name].get("command", source.command) == source.command, name
    for block in report.BLOCKS:
        command = data[block.data].get("command", report.SOURCES[block.data].command)
        text = block.render(data[block.data])
        assert report.wrapped(command.split(" && ")[0]) in text, f"{block.page}: block {block.name}"


def test_the_committed_baselines_cover_both_protocols_and_every_tuned_preset():
    data = json.loads(report.SOURCES["baselines"].path.read_text())
    assert set(data["paper_circle"]["flights"]) == set(PROTOCOLS)
    for rows in data["paper_circle"]["flights"].values():
        assert set(rows) == set(ROLES)
    assert set(data["random"]["comparisons"]) == set(PROTOCOLS) and set(data["tuning"]) == set(ROLES)
    assert len({study["flights"] for study in data["tuning"].values()}) == 1  # one budget for all
    for role, baseline in PROTOCOLS["tuned"].items():  # the results are those of the shipped presets
        assert data["tuning"][role]["fields"] == tuned_presets(baseline.family)[baseline.preset]["fields"], role


def test_a_page_without_its_markers_is_an_error_naming_it():
    with pytest.raises(ValueError, match="README.md: needs one <!-- baselines:begin -->"):
        report.replace_block("no markers here", "baselines", "x", report.README)


def test_the_cli_reference_does_not_depend_on_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    assert report.cli_page() == (report.DOCS / "cli.md").read_text(encoding="utf-8")


def test_the_readme_is_a_front_page_and_every_docs_page_stays_short():
    lines = report.README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_LINES, f"README.md: {len(lines)} lines"
    wide = [k + 1 for k, line in enumerate(lines) if len(line) > README_WIDTH]
    assert not wide, f"README.md: lines {wide} are wider than {README_WIDTH} characters"
    for page in PAGES:
        n = len(page.read_text(encoding="utf-8").splitlines())
        assert n <= PAGE_LINES, f"{page}: {n} lines"


@pytest.mark.parametrize("page", [report.README, *PAGES], ids=lambda p: str(p.relative_to(report.ROOT)))
def test_every_relative_link_resolves_to_a_file_of_the_repository(page):
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#")[0]).resolve()
        assert path.exists() and report.ROOT in path.parents, f"{page}: link {target} resolves to no file"


@pytest.mark.slow
def test_a_fresh_paper_reproduction_flies_the_committed_results(tmp_path):
    """``python evaluate.py`` from scratch; its flights (every row, the sweep, both protocols' baselines)
    must equal ``docs/data/paper.json`` exactly, wall times aside."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(report.ROOT), os.environ.get("PYTHONPATH", "")])}
    started = time.perf_counter()
    subprocess.run([sys.executable, str(report.ROOT / "evaluate.py"), "--out", str(tmp_path / "paper"), "--no-progress"],
                   cwd=tmp_path, env=env, check=True, capture_output=True, timeout=1800)
    print(f"python evaluate.py: {time.perf_counter() - started:.0f} s")
    fresh = report.collect("paper", {"paper": tmp_path / "paper"})
    committed = json.loads(report.SOURCES["paper"].path.read_text())
    assert fresh.keys() == committed.keys()
    for k, (new, old) in enumerate(zip(fresh["rows"], committed["rows"], strict=True)):
        assert new == old, f"row {k} ({old['preset']} {old['controller']} t_o={old['t_o']}) differs"
    assert fresh == committed
