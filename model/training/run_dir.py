"""A run directory that a failed ``cpuav train`` leaves as it found it.

A run that fails before its first checkpoint (a missing, empty or broken data root, a truncated
image in the first batches, a bad config) has nothing to resume: what it wrote is removed, and
the run directory itself with the folders made for it, so that ``--resume`` never meets a run
directory that holds no run. A run that fails later keeps its last good checkpoint, which
``--resume`` continues from.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path

from model.runtime import checkpoint
from model.training.train import LOSS_PLOT, METRICS, RUN_CONFIG, TENSORBOARD, check_run_dir

#: What a run writes beside its checkpoint.
RUN_FILES = (RUN_CONFIG, METRICS, LOSS_PLOT, TENSORBOARD)


@contextlib.contextmanager
def removed_unless_checkpointed(run_dir: Path, resume: bool) -> Iterator[None]:
    """:func:`~model.training.train.check_run_dir`, then the block; if the block fails while
    ``run_dir`` holds no checkpoint, the run files it wrote are removed, and the folders down to
    ``run_dir`` that the check made, once empty."""
    made = run_dir.absolute()
    while not made.parent.exists():
        made = made.parent
    made_here = not made.exists()
    check_run_dir(run_dir, resume)
    found = [name for name in RUN_FILES if (run_dir / name).exists()]
    try:
        yield
    except BaseException:
        if not (run_dir / checkpoint.LATEST).exists():
            _remove(run_dir, [name for name in RUN_FILES if name not in found])
            if made_here:
                _remove_empty_folders(run_dir.absolute(), made)
        raise


def _remove(run_dir: Path, names: list[str]) -> None:
    for name in names:
        path = run_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _remove_empty_folders(folder: Path, top: Path) -> None:
    """Remove ``folder`` and its parents up to ``top`` while they are empty."""
    while not any(folder.iterdir()):
        folder.rmdir()
        if folder == top:
            return
        folder = folder.parent
