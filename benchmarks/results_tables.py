"""Rewrite or check the generated tables of a Markdown file (:mod:`model.results.doc_tables`).

    python -m benchmarks.results_tables docs/benchmark.md           # rewrite every block
    python -m benchmarks.results_tables docs/benchmark.md --check   # exit 1 naming stale ones

``from=DIR`` in a block is relative to the repository root (``--root``);
``tests/model/results/test_doc_tables.py`` runs the check on docs/benchmark.md.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from benchmarks.environment import ROOT
from coperception_uavs.core import io
from model.results.doc_tables import TablesError, regenerate, stale_blocks


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("markdown", type=Path, help="file with generated blocks")
    parser.add_argument("--check", action="store_true", help="exit 1 if a block is stale")
    parser.add_argument("--root", type=Path, default=ROOT, help="where from=DIR is relative to")
    args = parser.parse_args(argv)
    text = args.markdown.read_text()
    try:
        if args.check:
            stale = stale_blocks(text, args.root)
            for block in stale:
                print(f"{args.markdown}: stale block {block}", file=sys.stderr)
            return 1 if stale else 0
        io.write_text(args.markdown, regenerate(text, args.root))
    except TablesError as e:
        print(f"{args.markdown}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
