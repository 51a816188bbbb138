"""Every results table of the docs, rendered from a results file committed in ``docs/data/``, and the
CLI reference, rendered from the commands' own ``--help``: so no figure or option is copied by hand.

    python tools/report.py collect paper          # results/paper/results.json -> docs/data/paper.json
    python tools/report.py collect bench bench_nmpc baselines   # the others (sources: --help)
    python tools/report.py collect pursuit --pursuit-knowledge results/pursuit-knowledge
    python tools/report.py collect pursuit_landscape     # the four pursuit landscapes (defaults)
    python tools/report.py collect agents pursuit_agents pursuit_gp # the agent study's evaluations
    python tools/report.py render                 # rewrite every rendered page and block
    python tools/report.py check                  # exit 1 if one differs from its rendering (CI's test)

A maintainer tool of the repository, not part of the installed package (it reads and rewrites
``README.md`` and ``docs/``). Each ``docs/data/<name>.json`` is one :data:`docs_data.SOURCES` entry;
the tables are made by :mod:`docs_tables`. A page is either rendered whole (:data:`PAGES`) or holds
blocks between ``<!-- <name>:begin -->`` and ``<!-- <name>:end -->`` lines (:data:`BLOCKS`);
everything outside a block is written by hand and holds no measured figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
from collections.abc import Callable
from pathlib import Path

from docs_data import DATA_DIR, DOCS, README, SOURCES, collect, load_data
from docs_tables import (
    agents_block,
    baselines_block,
    baselines_page,
    benchmark_table,
    cli_evaluate_page,
    cli_page,
    knowledge_cost_block,
    paper_tables,
    pursuit_landscape_block,
    sweep_table,
)

from impc_gym.utils.files import atomic_write_text, strict_json


@dataclasses.dataclass(frozen=True)
class Block:
    """A rendered part of a hand-written page: between ``<!-- name:begin -->`` and ``<!-- name:end -->``."""

    page: Path
    name: str
    data: str
    render: Callable[[dict], str]


BLOCKS = (
    Block(README, "baselines", "baselines", baselines_block),
    Block(DOCS / "results.md", "paper", "paper", paper_tables),
    Block(DOCS / "results.md", "sweep", "paper", sweep_table),
    Block(DOCS / "benchmarks.md", "bench", "bench", functools.partial(benchmark_table, name="bench")),
    Block(DOCS / "benchmarks.md", "bench_nmpc", "bench_nmpc", functools.partial(benchmark_table, name="bench_nmpc")),
    Block(DOCS / "pursuit.md", "knowledge_cost", "pursuit", knowledge_cost_block),
    Block(DOCS / "pursuit.md", "pursuit_landscape", "pursuit_landscape", pursuit_landscape_block),
    Block(DOCS / "pursuit-agents.md", "pursuit_agents", "pursuit_agents",
          functools.partial(agents_block, name="pursuit_agents", where="in pursuit")),
    Block(DOCS / "pursuit-agents.md", "pursuit_gp", "pursuit_gp",
          functools.partial(agents_block, name="pursuit_gp", where="in pursuit")),
    Block(DOCS / "training.md", "agents", "agents",
          functools.partial(agents_block, name="agents", where="on the default sampler")),
)
"""Every rendered block, with the :data:`SOURCES` entry it shows."""
PAGES = {DOCS / "baselines.md": lambda data: baselines_page(data["baselines"]),
         DOCS / "cli.md": lambda data: cli_page(),
         DOCS / "cli-evaluate.md": lambda data: cli_evaluate_page()}
"""Every page rendered whole, from all the data."""


def replace_block(text: str, name: str, block: str, where: Path) -> str:
    """``text`` with the part between the ``name`` block's begin and end lines replaced by ``block``."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{where}: needs one {begin} line and, after it, one {end} line")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    return f"{head}{begin}\n{block}\n{end}{tail}"


def rendered(data_dir: Path = DATA_DIR) -> dict[Path, str]:
    """``{page: its text as rendered from the data}``, for every rendered page and every page with blocks."""
    data = load_data(data_dir)
    pages = {page: render(data) for page, render in PAGES.items()}
    for block in BLOCKS:
        text = pages.get(block.page) or block.page.read_text(encoding="utf-8")
        pages[block.page] = replace_block(text, block.name, block.render(data[block.data]), block.page)
    return pages


def stale_pages(data_dir: Path = DATA_DIR) -> list[Path]:
    """The pages that differ from their rendering."""
    return [page for page, text in rendered(data_dir).items()
            if not page.exists() or page.read_text(encoding="utf-8") != text]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python tools/report.py", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    grab = sub.add_parser("collect", help="extract the pages' data from raw results into docs/data/")
    grab.add_argument("names", nargs="*", metavar="NAME",
                      help=f"which results files to collect: {', '.join(SOURCES)} (default baselines)")
    options = {option: default for source in SOURCES.values() for option, default in source.inputs.items()}
    for option, default in options.items():
        grab.add_argument(f"--{option.replace('_', '-')}", type=Path, default=Path(default),
                          help=f"raw results of {option} (default {default})")
    sub.add_parser("render", help="rewrite every rendered page and block from docs/data/")
    sub.add_parser("check", help="exit 1 if a page differs from its rendering")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "collect":
            DATA_DIR.mkdir(parents=True, exist_ok=True)
            unknown = sorted(set(args.names) - set(SOURCES))
            if unknown:
                raise ValueError(f"no results file named {', '.join(unknown)}; one of {', '.join(SOURCES)}")
            for name in args.names or ["baselines"]:
                paths = {option: getattr(args, option) for option in SOURCES[name].inputs}
                atomic_write_text(SOURCES[name].path, strict_json(collect(name, paths), indent=1))
                print(f"wrote {SOURCES[name].path}")
        elif args.command == "render":
            for page, text in rendered().items():
                atomic_write_text(page, text)
                print(f"wrote {page}")
        else:
            stale = stale_pages()
            if stale:
                print(f"stale: {', '.join(map(str, stale))}; run python tools/report.py render")
                return 1
    except ValueError as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
