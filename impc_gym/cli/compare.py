"""Compare two results: two ``results.json`` files of ``evaluate.py``, or two run folders of
``train.py``, every field and row identical except the times a run measured.

    python -m impc_gym.cli.compare results/paper/results.json other/paper/results.json
    python -m impc_gym.cli.compare runs/ucb-3 other/ucb-3

Same seed, same result is a promise of this package: a change that should not move a number (a
restructuring, a faster solver) is checked by running the same command before and after and comparing
the two outputs here. Exit status 0 when identical, 1 when not (each difference listed).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from impc_gym.utils.files import read_json, read_text, read_yaml

MEASURED_TIMES = frozenset({"wall_time_s", "solve_time_s"})
"""Fields that hold how long something took on this machine, not what it gave."""
RUN_TEXT_FILES = ("progress.csv", "eval.csv")
RUN_JSON_FILES = ("model.json", "checkpoint/state.json")


def without_times(value: Any, keys: frozenset[str] = MEASURED_TIMES) -> Any:
    """``value`` with every field named in ``keys`` removed, at any depth.

    Args:
        value: a JSON-like value (dicts, lists, scalars).
        keys: the field names to drop (default: :data:`MEASURED_TIMES`).
    """
    if isinstance(value, dict):
        return {key: without_times(item, keys) for key, item in value.items() if key not in keys}
    if isinstance(value, list):
        return [without_times(item, keys) for item in value]
    return value


def differences(first: Any, second: Any, where: str = "") -> Iterator[str]:
    """Each place where ``first`` and ``second`` (JSON-like values) differ, as ``where: first vs second``."""
    if type(first) is not type(second):
        yield f"{where}: {type(first).__name__} vs {type(second).__name__}"
    elif isinstance(first, dict):
        for key in sorted(set(first) | set(second)):
            if key not in first or key not in second:
                yield f"{where}.{key}: only in the {'second' if key not in first else 'first'}"
            else:
                yield from differences(first[key], second[key], f"{where}.{key}")
    elif isinstance(first, list):
        if len(first) != len(second):
            yield f"{where}: {len(first)} vs {len(second)} items"
        for index, (a, b) in enumerate(zip(first, second)):
            yield from differences(a, b, f"{where}[{index}]")
    elif first != second:
        yield f"{where}: {first!r} vs {second!r}"


def compare_run_folders(first: Path, second: Path) -> list[str]:
    """The differences of two ``train.py`` run folders: their rows, final model, checkpoint state and
    configuration (``out``, the folder's own path, aside)."""
    found = []
    for name in RUN_TEXT_FILES:
        if (first / name).is_file() or (second / name).is_file():
            if read_text(first / name, name) != read_text(second / name, name):
                found.append(f"{name}: the rows differ")
    for name in RUN_JSON_FILES:
        found += [f"{name}{line}" for line in differences(read_json(first / name, name), read_json(second / name, name))]
    configs = [read_yaml(folder / "config.yml", "run configuration") for folder in (first, second)]
    for config in configs:
        config.pop("out", None)
    found += [f"config.yml{line}" for line in differences(*configs)]
    return found


def compare(first: str | Path, second: str | Path) -> list[str]:
    """The differences of two results files or two run folders (module docstring); empty when identical.

    Args:
        first, second: two ``results.json`` files, or two ``train.py`` run folders.
    """
    first, second = Path(first), Path(second)
    if first.is_dir() and second.is_dir():
        return compare_run_folders(first, second)
    if first.is_dir() or second.is_dir():
        raise ValueError(f"{first} and {second}: compare two results files or two run folders, not one of each")
    return list(differences(without_times(read_json(first, "results")), without_times(read_json(second, "results"))))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m impc_gym.cli.compare", description=__doc__.split("\n\n")[0])
    parser.add_argument("first", help="a results.json file or a train.py run folder")
    parser.add_argument("second", help="the same kind of output to compare it with")
    args = parser.parse_args(argv)
    try:
        found = compare(args.first, args.second)
    except (OSError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    for line in found[:50]:
        print(line)
    print(f"{args.first} vs {args.second}: " + ("identical (measured times aside)" if not found
                                                 else f"{len(found)} differences"))
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
