"""What every subcommand shares: the one-line-error parser, argument types, common options and the
progress bars (the CLI owns the terminal)."""

from __future__ import annotations

import argparse
import contextlib
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from coperception_uavs.core.errors import UserError


class Parser(argparse.ArgumentParser):
    """argparse that reports a bad argument as one line (no usage dump) with exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UserError(f"{self.prog}: {message}")


def int_at_least(minimum: int) -> Callable[[str], int]:
    """argparse type: an integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


non_negative_int, positive_int = int_at_least(0), int_at_least(1)


def positive_length(text: str) -> float:
    """argparse type: a finite number > 0 (metres)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def shard(text: str) -> tuple[int, int]:
    """argparse type: ``I/N`` with 0 <= I < N."""
    try:
        index, count = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N, got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"need 0 <= I < N, got {text!r}")
    return index, count


def unit_float(text: str) -> float:
    """argparse type: a finite number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a value in [0, 1], got {text!r}")
    return value


def number_list(
    cast: Callable[[str], Any], minimum: float, maximum: float = math.inf
) -> Callable[[str], tuple]:
    """argparse type: a comma-separated list of finite numbers in [``minimum``, ``maximum``]."""

    def parse(text: str) -> tuple:
        try:
            values = tuple(cast(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected numbers separated by commas, got {text!r}"
            ) from None
        if not values or any(not (minimum <= v <= maximum and math.isfinite(v)) for v in values):
            bounds = f">= {minimum}" if maximum == math.inf else f"in [{minimum}, {maximum}]"
            raise argparse.ArgumentTypeError(f"expected finite values {bounds}, got {text!r}")
        return values

    return parse


def add_config_args(p: argparse.ArgumentParser) -> None:
    """``--preset/--config/--set/--seed``: the generation config of ``generate`` and ``preview``."""
    p.add_argument(
        "--preset", help="tiny | small | paper | swarm10 (default tiny, unless --config is given)"
    )
    p.add_argument("--config", type=Path, help="YAML file of config sections")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one config value (YAML syntax), e.g. swarm.num_uavs=3 (repeatable)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="generation seed (default 0)")


def resolve_config(args: argparse.Namespace):
    """The generation config named by :func:`add_config_args`' options."""
    from coperception_uavs.core import config

    return config.resolve(args.preset, args.config, args.overrides)


def add_version_arg(p: argparse.ArgumentParser) -> None:
    """``--version V``: every command that reads a dataset takes it."""
    p.add_argument(
        "--version",
        default=None,
        metavar="V",
        help="dataset version folder under DATAROOT (needed only when it holds several)",
    )


@contextlib.contextmanager
def progress_bar(desc: str, unit: str, **kwargs: Any) -> Iterator[Callable[[int, int], None]]:
    """An ``on_progress(done, total)`` callback drawing a tqdm bar on stderr (made on first call)."""
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, **kwargs)
        bar.update(done - bar.n)

    try:
        yield update
    finally:
        if bar is not None:
            bar.close()


#: The step bar without tqdm's own rate and ETA, which count the first step (start-up
#: included) and the steps before a resume: the reports' moving-window ones replace them.
STEP_BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"


class StepBar:
    """A tqdm bar opened at the first report, so that errors found before any step is taken
    (a bad dataset, a bad config) stay one line on stderr. It shows the loss, and the steps/s
    and ETA of the reports (``model.training.train.StepRate``: a moving window, the first step
    left out)."""

    def __init__(self, desc: str):
        self.desc = desc
        self.bar = None

    def update(self, report) -> None:
        """``report``: a ``model.training.train.StepReport`` (the first, before any step, has no loss)."""
        from tqdm import tqdm

        if self.bar is None:  # opened before the first step, so its rate and ETA count it
            self.bar = tqdm(
                total=report.total_steps,
                initial=report.step,
                unit="step",
                desc=self.desc,
                dynamic_ncols=True,
                bar_format=STEP_BAR_FORMAT,
            )
        if report.loss is not None:
            rate = "-" if report.steps_per_s is None else f"{report.steps_per_s:.2f}"
            eta = "-" if report.eta_s is None else self.bar.format_interval(report.eta_s)
            self.bar.set_postfix_str(
                f"loss {report.loss:.3f}, {rate} steps/s, ETA {eta}", refresh=False
            )
        self.bar.update(report.step - self.bar.n)

    def __enter__(self) -> StepBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()
