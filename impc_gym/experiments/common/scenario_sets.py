"""Scenario sets named on a command line: ``paper``, ``random:N`` (drawn from a seed stream) or a JSON file.

Every command that flies a set of scenarios (evaluation, landscape, tuning, training's evaluation
set) reads it here, so that one spec means the same scenarios everywhere. ``random:N`` with seed
``S`` draws from ``numpy.random.default_rng(SeedSequence(S, spawn_key=(stream,)))``
(:mod:`impc_gym.core.seeding`); each use has its own stream, so no evaluation scenario is ever a tuning or
training one, whatever the seeds.
"""

from __future__ import annotations

from pathlib import Path

from impc_gym.core import seeding
from impc_gym.core.scenarios import MAX_SCENARIOS, Scenario, ScenarioSampler, paper_scenario
from impc_gym.utils.files import read_json


def random_scenarios(n: int, seed: int, stream: int = seeding.TEST, sampler=None) -> list[dict]:
    """``n`` scenario dicts drawn from one seed stream.

    Args:
        n: how many, at most :data:`~impc_gym.core.scenarios.MAX_SCENARIOS`.
        seed: the seed of the stream.
        stream: the first spawn-key word (:mod:`impc_gym.core.seeding`), which keeps the uses apart.
        sampler: a :class:`~impc_gym.core.scenarios.ScenarioSampler`, its defaults when ``None``.
    """
    if not 0 <= n <= MAX_SCENARIOS:
        raise ValueError(f"{n} scenarios asked for; at most {MAX_SCENARIOS} are drawn at a time")
    rng = seeding.stream_rng(seed, stream)
    sampler = sampler or ScenarioSampler()
    return [sampler.sample(rng).to_dict() for _ in range(int(n))]


def load_scenarios(spec: str, seed: int, sampler=None) -> list[dict]:
    """The scenario dicts of ``spec``: ``paper``, ``random:N`` or a JSON file (a list of scenario
    dicts, or ``{"scenarios": [...]}``).

    Args:
        spec: the ``--scenarios`` text.
        seed: the seed of ``random:N`` (its TEST stream).
        sampler: the sampler of ``random:N`` (its defaults when ``None``).
    """
    if spec == "paper":
        return [paper_scenario().to_dict()]
    if spec.startswith("random:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError as e:
            raise ValueError(f"--scenarios {spec!r}: expected random:N with an integer N") from e
        if not 1 <= n <= MAX_SCENARIOS:
            raise ValueError(f"--scenarios {spec!r}: N must be in [1, {MAX_SCENARIOS}]")
        return random_scenarios(n, seed, seeding.TEST, sampler)
    if not Path(spec).is_file():
        raise ValueError(f"--scenarios {spec!r}: not 'paper', 'random:N' or an existing JSON file")
    return scenario_file(Path(spec))


def scenario_file(path: Path) -> list[dict]:
    """The scenario dicts of a JSON file (a list, or ``{"scenarios": [...]}``), each checked by
    :meth:`~impc_gym.core.scenarios.Scenario.from_dict`; errors name the file and the item."""
    data = read_json(path, "scenario file")
    if isinstance(data, dict) and "scenarios" in data:
        data = data["scenarios"]
    if not isinstance(data, list) or not data or len(data) > MAX_SCENARIOS:
        raise ValueError(f"{path}: expected a non-empty JSON list of at most {MAX_SCENARIOS} scenario dicts")
    out = []
    for i, d in enumerate(data):
        try:
            out.append(Scenario.from_dict(d).to_dict())
        except ValueError as e:
            raise ValueError(f"{path}: scenario [{i}]: {e}") from None
    return out

