"""The results pages are renderings of the committed results data: they cannot drift from it."""

from __future__ import annotations

import json

import pytest

from impc_gym import report
from impc_gym.controllers.tuned_presets import tuned_presets
from impc_gym.experiments.baselines import PROTOCOLS, ROLES


def test_the_baselines_page_and_the_readme_block_are_the_rendering_of_the_committed_data():
    for page, text in report.rendered().items():
        assert page.read_text(encoding="utf-8") == text, f"{page} is stale: python -m impc_gym.report render"


def test_the_committed_data_covers_both_protocols_and_every_tuned_preset():
    data = json.loads(report.DATA.read_text())
    assert set(data["paper_circle"]["flights"]) == set(PROTOCOLS)
    for rows in data["paper_circle"]["flights"].values():
        assert set(rows) == set(ROLES)
    assert set(data["random"]["comparisons"]) == set(PROTOCOLS) and set(data["tuning"]) == set(ROLES)
    assert len({study["flights"] for study in data["tuning"].values()}) == 1  # one budget for all
    for role, baseline in PROTOCOLS["tuned"].items():  # the results are those of the shipped presets
        assert data["tuning"][role]["fields"] == tuned_presets(baseline.family)[baseline.preset]["fields"], role


def test_a_page_without_its_markers_is_an_error_naming_it(tmp_path):
    with pytest.raises(ValueError, match="README.md: needs one"):
        report.replace_block("no markers here", "x", report.README)
