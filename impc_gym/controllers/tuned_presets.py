"""The presets the controller tuning protocol (:mod:`impc_gym.experiments.tuning.tuning`) produced, read from the shipped
``impc_gym/tuned_presets.yml``.

The file is data that ``impc-tune`` writes (each study's ``preset.yml``): per settings family
(``cascade`` for :class:`~impc_gym.controllers.MPCSettings`, ``nmpc`` for
:class:`~impc_gym.controllers.NMPCSettings`) a mapping of preset names to ``base`` (the preset the
study's fields change, possibly one of the same file defined above it), ``fields`` (the chosen
values) and ``study`` (the command that regenerates it and what it measured). This module reads
and checks it; :func:`with_tuned` adds a family's tuned presets to its hand-made ones, and
:class:`Presets` does so on first use (importing the package reads no file).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from functools import cached_property
from pathlib import Path
from typing import Any

from impc_gym.utils.files import read_yaml

TUNED_PRESETS_FILE = Path(__file__).resolve().parents[1] / "tuned_presets.yml"
FAMILIES = ("cascade", "nmpc")


def tuned_presets(family: str, path: str | Path = TUNED_PRESETS_FILE) -> dict[str, dict]:
    """``{name: {"base": str, "fields": dict, "study": dict}}`` of ``family`` in file order.

    Raises:
        ValueError: a malformed file, naming the file, the preset and the field.
    """
    data = read_yaml(path, "tuned-presets file") or {}
    if not isinstance(data, dict) or set(data) - set(FAMILIES):
        raise ValueError(f"{path}: must map settings families {list(FAMILIES)} to presets, got {sorted(data)}")
    presets = data.get(family) or {}
    if not isinstance(presets, dict):
        raise ValueError(f"{path}: {family}: must map preset names to entries")
    for name, entry in presets.items():
        where = f"{path}: {family}: {name}"
        if not isinstance(entry, dict) or set(entry) != {"base", "fields", "study"}:
            raise ValueError(f"{where}: must have exactly the fields base, fields and study")
        if not isinstance(entry["base"], str) or not isinstance(entry["fields"], dict) \
                or not isinstance(entry["study"], dict):
            raise ValueError(f"{where}: base must be a preset name, fields and study mappings")
    return presets


def with_tuned(family: str, presets: dict[str, Any], path: str | Path = TUNED_PRESETS_FILE) -> dict[str, Any]:
    """``presets`` (a family's hand-made settings by name) and, after them, the family's tuned presets
    of the file, each its base with its fields replaced.

    Raises:
        ValueError: an unknown base or field, or a value out of its range, naming the file and preset.
    """
    out = dict(presets)
    for name, entry in tuned_presets(family, path).items():
        if entry["base"] not in out:
            raise ValueError(f"{path}: {family}: {name}: base {entry['base']!r} is not a preset above it "
                             f"({sorted(out)})")
        try:
            out[name] = dataclasses.replace(out[entry["base"]], **entry["fields"])
        except (TypeError, ValueError) as error:
            raise ValueError(f"{path}: {family}: {name}: fields: {error}") from None
    return out


class Presets(Mapping[str, Any]):
    """A family's settings by name: its hand-made presets and, after them, the file's tuned ones
    (:func:`with_tuned`), read and checked when first looked up, not at import, so that a package
    import reads no file and a malformed file is reported where a preset is asked for.

    Args:
        family: the settings family in the file (one of :data:`FAMILIES`).
        presets: the family's hand-made settings by name.
        path: the tuned-presets file.
    """

    def __init__(self, family: str, presets: dict[str, Any], path: str | Path = TUNED_PRESETS_FILE):
        self._family, self._hand_made, self._path = family, dict(presets), path

    @cached_property
    def _presets(self) -> dict[str, Any]:
        return with_tuned(self._family, self._hand_made, self._path)

    def __getitem__(self, name: str) -> Any:
        return self._presets[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._presets)

    def __len__(self) -> int:
        return len(self._presets)

    def __repr__(self) -> str:
        return f"Presets({self._family!r}, {sorted(self._hand_made)} and the tuned ones of {self._path})"
