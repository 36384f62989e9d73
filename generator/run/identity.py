"""The identity of a generation run: what a resume or a merge must share with the run that began.

Same identity ⇒ the same bytes: the seed and the config fix the scenes, and the code (package
version, code revision), MuJoCo, the GL renderer and the picture encoders fix the pictures. It
is kept in ``DATAROOT/.cpuav/run.json``; a resume under another identity, or a merge of parts of
different identities, is refused with the differences named.
"""

from __future__ import annotations

import logging
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import coperception_uavs
from coperception_uavs.core import config_io
from coperception_uavs.core.config import GenerationConfig
from generator.export import encode
from generator.render import gl

log = logging.getLogger(__name__)

#: Keys of an identity beyond seed and config, with the words that name them in messages.
ENVIRONMENT: dict[str, str] = {
    "package_version": "package version",
    "code_revision": "code revision",
    "mujoco_version": "MuJoCo version",
    "gl_renderer": "GL renderer",
    "encoders": "picture encoders",
}
_SHOWN_CONFIG_KEYS = 3  # a message names at most this many differing config keys


def code_revision() -> str | None:
    """The git commit of the checkout holding this package, or ``None`` (not a checkout, no git).

    Uncommitted changes are not seen: the revision names the commit they sit on.
    """
    root = Path(coperception_uavs.__file__).resolve().parents[1]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--show-toplevel", "HEAD"],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout.split()
    except (OSError, subprocess.SubprocessError) as e:
        log.info("no code revision: %s", e)
        return None
    # An installed package can sit inside someone else's repository: only our own checkout counts.
    if len(out) != 2 or Path(out[0]).resolve() != root:
        return None
    return out[1]


def environment() -> dict[str, Any]:
    """This process's package version, code revision, MuJoCo version, GL renderer and the
    versions of the libraries that encode the pictures (JPEG: OpenCV; PNG deflate: ISA-L)."""
    return {
        "package_version": coperception_uavs.__version__,
        "code_revision": code_revision(),
        "mujoco_version": gl.mujoco.__version__,
        "gl_renderer": gl.renderer(),
        "encoders": encode.versions(),
    }


def run_identity(cfg: GenerationConfig, seed: int) -> dict[str, Any]:
    """The identity of generating ``cfg`` with ``seed`` here (JSON-ready)."""
    return {"seed": seed, "config": config_io.to_dict(cfg), **environment()}


def environment_of(identity: Mapping[str, Any]) -> dict[str, Any]:
    """The environment part of a recorded identity (``None`` for keys it lacks)."""
    return {key: identity.get(key) for key in ENVIRONMENT}


def differences(recorded: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """What differs between two identities, one phrase each, e.g. ``"seed was 7, now 8"``."""
    out = []
    if recorded.get("seed") != current.get("seed"):
        out.append(f"seed was {recorded.get('seed')}, now {current.get('seed')}")
    paths = _differing_paths(recorded.get("config"), current.get("config"), ())
    for path in paths[:_SHOWN_CONFIG_KEYS]:
        was, now = _at(recorded.get("config"), path), _at(current.get("config"), path)
        out.append(f"config {'.'.join(path) or '(all of it)'} was {was!r}, now {now!r}")
    if len(paths) > _SHOWN_CONFIG_KEYS:
        out.append(f"{len(paths) - _SHOWN_CONFIG_KEYS} more config keys differ")
    for key, words in ENVIRONMENT.items():
        if recorded.get(key) != current.get(key):
            out.append(f"{words} was {recorded.get(key)!r}, now {current.get(key)!r}")
    return out


def _differing_paths(a: Any, b: Any, path: tuple[str, ...]) -> list[tuple[str, ...]]:
    """Key paths (``("swarm", "num_uavs")``) at which two nested dicts differ."""
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [] if a == b else [path]
    keys = [*a, *(k for k in b if k not in a)]
    return [d for k in keys for d in _differing_paths(a.get(k), b.get(k), (*path, k))]


def _at(tree: Any, path: tuple[str, ...]) -> Any:
    for key in path:
        tree = tree.get(key) if isinstance(tree, dict) else None
    return tree
