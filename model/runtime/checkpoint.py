"""Checkpoints: one format, one loader (:func:`load`) for every command.

A checkpoint is a ``torch.save`` of plain containers and tensors, read back with
``torch.load(weights_only=True)``, so nothing a file carries is ever executed. :func:`load`
checks that the file is one of ours (format name and version, a known method, a config that
validates) and raises :class:`CheckpointError` (a :class:`UserError`: one line, exit 2)
otherwise. Wherever a checkpoint is asked for, a run directory (its latest checkpoint) or a
checkpoint file are both accepted.
"""

from __future__ import annotations

import io
import os
import pickle
import pickletools
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from coperception_uavs import __version__
from coperception_uavs.core.errors import ConfigError, UserError
from coperception_uavs.core.io import atomic_path
from model.config import RunConfig, run_config_from_dict, run_config_to_dict
from model.methods.registry import METHODS

FORMAT = "coperception-uavs-checkpoint"
FORMAT_VERSION = 1
#: File name of a run directory's latest checkpoint.
LATEST = "checkpoint.pt"
#: How a zip (what ``torch.save`` writes) starts, and the record that ends its directory.
_ZIP_START, _ZIP_END = b"PK\x03\x04", b"PK\x05\x06"
#: The end record (22 bytes) ends a zip, or comes before a comment of up to 64 KiB.
_ZIP_END_BYTES = 22
_ZIP_END_SEARCH = _ZIP_END_BYTES + 65535
#: Bytes read from a file's start: enough for the payload pickle up to ``file_bytes``.
_HEAD_BYTES = 4096


class CheckpointError(UserError):
    """A path that is not a checkpoint of this project (or not a readable one)."""


@dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint holds: the run's config, the step it was taken at, the model weights,
    and (for resuming) the optimiser, scheduler and random states."""

    path: Path
    config: RunConfig
    step: int
    model: dict[str, torch.Tensor]
    training: dict[str, Any]

    @property
    def method(self) -> str:
        return self.config.model.method


def resolve_path(path: str | Path) -> Path:
    """The checkpoint file of ``path``: the file itself, or a run directory's latest."""
    p = Path(path)
    if p.is_dir():
        p = p / LATEST
        if not p.is_file():
            raise CheckpointError(f"{path}: run directory has no {LATEST}")
    elif not p.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file or run directory")
    return p


def save(
    path: str | Path,
    config: RunConfig,
    step: int,
    model_state: dict[str, torch.Tensor],
    training: dict[str, Any],
) -> None:
    """Write a checkpoint atomically (a killed save never leaves a half file under ``path``)."""
    payload = {
        "format": FORMAT,
        "file_bytes": _size_field(0),  # first, so that a truncated file still tells it
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "method": config.model.method,
        "config": run_config_to_dict(config),
        "step": int(step),
        "model": model_state,
        "training": training,
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    payload["file_bytes"] = _size_field(buffer.tell())  # a field of fixed width: the same size
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getbuffer())


def _size_field(size: int) -> str:
    """The checkpoint's own size in bytes, at a width that does not depend on it."""
    return f"{size:020d}"


def _read(path: Path) -> Any:
    """The payload of ``path``, or a :class:`CheckpointError` saying what the file is."""
    problem = _not_whole(path)
    if problem is not None:
        raise CheckpointError(f"{path}: {problem}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(
            f"{path}: a torch file, not a checkpoint of this toolkit (it holds objects that a "
            "safe load refuses)"
        ) from None
    except OSError as e:
        raise CheckpointError(f"{path}: cannot read ({e.strerror})") from None
    except Exception as e:  # noqa: BLE001 - a damaged or foreign zip fails in many ways
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(
            f"{path}: a damaged checkpoint ({type(e).__name__}: {first.split('. ')[0]})"
        ) from None


def _not_whole(path: Path) -> str | None:
    """What ``path`` is when it is not a whole ``torch.save`` zip: empty, text, something
    else, or a zip cut short (with the bytes read and, from the ``file_bytes`` field that
    :func:`save` writes first, the bytes expected); None for a whole one."""
    try:
        with open(path, "rb") as f:
            head = f.read(_HEAD_BYTES)
            size = f.seek(0, os.SEEK_END)
            f.seek(max(0, size - _ZIP_END_SEARCH))
            tail = f.read()
    except OSError as e:
        return f"cannot read ({e.strerror})"
    if not head:
        return "an empty file (0 bytes), not a checkpoint"
    if not head.startswith(_ZIP_START):
        return f"not a checkpoint ({'a text file' if _is_text(head) else 'not a torch.save file'})"
    end = tail.rfind(_ZIP_END)
    if end >= 0 and len(tail) - end >= _ZIP_END_BYTES:
        return None
    expected = _declared_size(head)
    wanted = "its end is missing" if expected is None else f"{expected} expected"
    return f"a truncated checkpoint ({size} bytes read, {wanted})"


def _is_text(head: bytes) -> bool:
    try:
        return b"\0" not in head and bool(head.decode("utf-8"))
    except UnicodeDecodeError:
        return False


def _declared_size(head: bytes) -> int | None:
    """The ``file_bytes`` of the payload pickle (the zip's first entry, stored as it is), read
    opcode by opcode without building anything, so a pickle cut short still tells it."""
    previous = None
    try:
        name_length, extra_length = struct.unpack_from("<HH", head, 26)
        for _, arg, _ in pickletools.genops(head[30 + name_length + extra_length :]):
            if previous == "file_bytes" and isinstance(arg, str):
                return int(arg) if arg.isdigit() else None
            previous = arg if isinstance(arg, str) else previous
    except (struct.error, ValueError):  # cut in the zip header or the pickle, or an older file
        pass
    return None


def _square_if_unset(config: Any) -> Any:
    """A saved config whose ``model.grid`` has no ``width_m`` predates the key: it was trained on
    a square, which ``width_m = 0`` keeps (the default is now a rectangle)."""
    grid = config.get("model", {}).get("grid") if isinstance(config, dict) else None
    if not isinstance(grid, dict) or "width_m" in grid:
        return config
    return {**config, "model": {**config["model"], "grid": {**grid, "width_m": 0.0}}}


def load(path: str | Path) -> Checkpoint:
    """The checkpoint at ``path`` (file or run directory), checked to be one of ours."""
    file = resolve_path(path)
    payload = _read(file)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{file}: not a coperception-uavs checkpoint")
    version = payload.get("format_version")
    written = f"written by coperception-uavs {payload.get('package_version', '?')}"
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{file}: a checkpoint of another version (format version {version!r}, {written}); "
            f"coperception-uavs {__version__} reads format version {FORMAT_VERSION}"
        )
    if payload.get("method") not in METHODS:
        raise CheckpointError(f"{file}: unknown method {payload.get('method')!r}")
    try:
        config = run_config_from_dict(_square_if_unset(payload.get("config")))
    except ConfigError as e:
        raise CheckpointError(
            f"{file}: invalid config in checkpoint ({e}; {written}, this is {__version__})"
        ) from None
    if config.model.method != payload["method"]:
        raise CheckpointError(f"{file}: method and config disagree")
    model_state, step = payload.get("model"), payload.get("step")
    if not isinstance(model_state, dict) or not isinstance(step, int):
        raise CheckpointError(f"{file}: checkpoint lacks model weights or step")
    training = payload.get("training")
    return Checkpoint(
        file, config, step, model_state, training if isinstance(training, dict) else {}
    )


#: State-dict prefixes of the part every method shares: the camera encoder and the head.
BACKBONE_PREFIXES = ("encoder.", "head.")
#: The single-agent fusion block (Where2comm's ``fusion``, every full-map baseline's
#: single-agent path): carried too when both sides configure it alike (``model.fusion.attention``).
FUSION_PREFIX = "fusion."


def load_backbone(detector: nn.Module, ckpt: Checkpoint) -> None:
    """Start ``detector`` (of any method) from ``ckpt``: its encoder and head weights, and its
    single-agent fusion block where both have one of the same ``model.fusion.attention`` config (the fair
    start: a detector loaded from a ``no_collab`` checkpoint starts at ``no_collab``'s outputs
    where its neighbours have nothing to add: docs/model.md, "Fair start")."""
    state = detector.state_dict()
    wanted = [k for k in state if k.startswith(BACKBONE_PREFIXES)]
    missing = [k for k in wanted if k not in ckpt.model]
    if missing:
        raise CheckpointError(f"{ckpt.path}: no encoder and head weights ({missing[0]} missing)")
    cfg = getattr(detector, "cfg", None)
    if cfg is not None and cfg.fusion == ckpt.config.model.fusion:
        wanted += [k for k in state if k.startswith(FUSION_PREFIX) and k in ckpt.model]
    try:
        detector.load_state_dict({k: ckpt.model[k] for k in wanted}, strict=False)
    except RuntimeError as e:
        first = str(e).strip().splitlines()[-1].strip()
        raise CheckpointError(
            f"{ckpt.path}: encoder or head weights do not fit ({first})"
        ) from None
