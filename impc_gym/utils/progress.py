"""What the long commands share: a progress bar (tqdm on stderr; a silent stand-in without tqdm)
and writing a finished figure."""

from __future__ import annotations

import sys
from pathlib import Path

from impc_gym.utils.files import atomic_file


class _Silent:
    """The part of tqdm's interface the commands use, doing nothing."""

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str) -> None:
        pass

    def refresh(self) -> None:
        pass

    total = 0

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


class CompileSteps:
    """A listener of :func:`impc_gym.core.codegen.on_compile` that counts each compile as one more step of
    ``bar`` and names it while it runs, so that a bar does not sit still (or at 100 %) for the minute
    a cold cache takes."""

    def __init__(self, bar):
        self.bar = bar

    def __call__(self, event) -> None:
        if event.seconds is None:
            self.bar.total += 1
            self.bar.set_postfix_str(f"compiling {event.description} (once)")
            self.bar.refresh()
        else:
            self.bar.update()


def save_figure(fig, directory: Path, name: str) -> str:
    """Lay out, write ``directory / name`` (110 dpi, atomically) and close ``fig``; returns ``name``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_file(Path(directory) / name, "wb") as f:
        fig.savefig(f, dpi=110, format=Path(name).suffix.lstrip("."))
    plt.close(fig)
    return name
