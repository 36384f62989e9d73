"""``cpuav``: the command line. Owns the terminal; every user error is one line and exit 2.

The composition root of the project (the one place that wires generator, devkit and model):
one module per group of subcommands, one parser-building function per subcommand.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence

from coperception_uavs import __version__
from coperception_uavs.cli import dataset_commands, demo, model_commands, samples
from coperception_uavs.cli.args import Parser
from coperception_uavs.core.errors import UserError

#: What idle OpenMP threads do: sleep (GNU OpenMP, torch's, spins first). On a busy 2-core
#: machine a spinning thread takes the cores from the working ones; sleeping, a default training
#: step took about half the wall and CPU time (docs/benchmark.md, "Training step profile"). Set
#: before torch is loaded; a value in the environment wins.
OMP_WAIT_POLICY = "PASSIVE"


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="cpuav", description="CoPerception-UAVs dataset toolkit")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}", help="print the version"
    )
    sub = parser.add_subparsers(
        dest="command",
        required=True,
        parser_class=Parser,
        help="what to do (cpuav COMMAND --help lists its options)",
    )
    for add in (
        *dataset_commands.ADD_PARSERS,
        samples.add_list_samples,
        *model_commands.ADD_PARSERS,
        demo.add_demo,
    ):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", OMP_WAIT_POLICY)
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.INFO if args.verbose else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        func: Callable[[argparse.Namespace], int] = args.func
        return func(args)
    except UserError as e:
        print(_one_line(str(e)), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `cpuav stats DATAROOT | head`
        sys.stderr.close()
        return 141
    except OSError as e:  # a path the system refuses (name too long, permission denied, ...)
        print(_one_line(f"cpuav: {e}"), file=sys.stderr)
        return 2


def _one_line(message: str) -> str:
    """``message`` with its line breaks escaped (a path may hold them): one line on stderr."""
    return "".join(
        c.encode("unicode_escape").decode("ascii") if len(f"a{c}b".splitlines()) > 1 else c
        for c in message
    )
