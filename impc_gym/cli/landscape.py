"""The combined table of several ``evaluate.py landscape`` runs (controller x sampler x reward)."""

from __future__ import annotations

import argparse
from pathlib import Path

from impc_gym.experiments.studies.landscape_report import combined_table
from impc_gym.utils.files import read_json


def main(argv: list[str] | None = None) -> int:
    """``python -m impc_gym.cli.landscape DIR [DIR ...]``: the combined table of the landscapes in the
    directories (their ``summary.json``), nothing flown.

    Args:
        argv: the arguments (``None``: the command line's).
    """
    parser = argparse.ArgumentParser(description=main.__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", help="output directories of evaluate.py landscape")
    args = parser.parse_args(argv)
    summaries = []
    for d in args.dirs:
        path = Path(d) / "summary.json"
        if not path.is_file():
            parser.error(f"{d}: no summary.json (not an evaluate.py landscape output)")
        summaries.append(read_json(path, "landscape summary"))
    print(combined_table(summaries), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
