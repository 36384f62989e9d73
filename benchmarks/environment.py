"""Where a benchmark ran: the commit, the versions and the machine, recorded as ``env.json``
beside its results (docs/benchmark.md shows it through :mod:`model.results.doc_tables`)."""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

from coperception_uavs.core import io
from model.results.doc_tables import ENV

ROOT = Path(__file__).resolve().parents[1]
#: Distributions whose versions env.json records.
PACKAGES = ("torch", "numpy", "mujoco", "nuscenes-devkit")


def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else ""


def _cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _gpu() -> str | None:
    import torch

    return torch.cuda.get_device_name(0) if torch.cuda.is_available() else None


def environment(repo: Path = ROOT) -> dict[str, Any]:
    """The commit (and whether the work tree had changes), the versions of Python and of
    :data:`PACKAGES`, and the machine: cores usable and present, memory, CPU model, GPU."""
    versions = {"python": platform.python_version()}
    versions.update({name: importlib.metadata.version(name) for name in PACKAGES})
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return {
        "commit": _git(repo, "rev-parse", "HEAD"),
        "dirty": bool(_git(repo, "status", "--porcelain", "--untracked-files=no")),
        "versions": versions,
        "machine": {
            "cores": len(os.sched_getaffinity(0)),
            "cores_present": os.cpu_count(),
            "memory_gib": round(memory / 2**30, 1),
            "cpu_model": _cpu_model(),
            "gpu": _gpu(),
            "system": f"{platform.system()} {platform.release()} {platform.machine()}",
        },
    }


def write_env(out_dir: str | Path, repo: Path = ROOT) -> Path:
    """``out_dir/env.json`` of :func:`environment` (atomically)."""
    path = Path(out_dir) / ENV
    io.write_text(path, json.dumps(environment(repo), indent=1) + "\n")
    return path
