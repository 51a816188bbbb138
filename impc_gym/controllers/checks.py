"""The range check every settings dataclass of the controllers runs on its numeric fields, so that a
bad value is refused where it is set, with the class, the field and the allowed range named."""

from __future__ import annotations

import math


def check_number(owner: str, name: str, value, lo: float, hi: float) -> None:
    """Refuse ``value`` unless it is a finite real number (not a bool) in ``[lo, hi]``.

    Args:
        owner: the settings class's name, for the message.
        name: the field's name.
        value: the field's value.
        lo, hi: the allowed range, both ends included.

    Raises:
        ValueError: naming ``owner.name``, the range and the value.
    """
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and lo <= value <= hi):
        raise ValueError(f"{owner}.{name} must be in [{lo}, {hi}], got {value!r}")
