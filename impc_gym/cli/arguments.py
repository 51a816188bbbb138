"""The argparse types of the commands: a value is checked where it is parsed, so that a bad one is a
usage error naming its option and what is allowed."""

from __future__ import annotations

import argparse


def folder_argument(text: str) -> str:
    """An argparse ``type`` of the output-folder options: any path but the empty one (which would
    otherwise silently mean the default folder)."""
    if not text:
        raise argparse.ArgumentTypeError("an empty path; name a folder")
    return text


def bounded(kind, low, high=None, low_open=False):
    """An argparse type: ``kind`` in ``[low, high]`` (``(low, ...`` with ``low_open``), else a CLI error
    that says what is allowed (argparse adds the option's name).

    Args:
        kind: ``int`` or ``float``.
        low: the lowest value allowed.
        high: the highest (``None``: no bound).
        low_open: ``low`` itself is not allowed.
    """
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        too_low = value <= low if low_open else value < low
        if value != value or too_low or (high is not None and value > high):
            interval = f"{'(' if low_open else '['}{low}, {high if high is not None else 'inf'}{']' if high else ')'}"
            raise argparse.ArgumentTypeError(f"{text} is outside the allowed range {interval}")
        return value
    return parse
