"""One progress bar for the long commands (tqdm on stderr; a silent stand-in without tqdm)."""

from __future__ import annotations

import sys


class _Silent:
    """The part of tqdm's interface the commands use, doing nothing."""

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, desc: str, unit: str, enabled: bool = True):
    """A tqdm bar, or a silent stand-in when ``enabled`` is false or tqdm (a ``train`` extra) is missing."""
    if enabled:
        try:
            from tqdm import tqdm
        except ImportError:
            return _Silent()
        return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr)
    return _Silent()
