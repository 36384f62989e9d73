"""benchmarks/environment.py: env.json names the commit, the versions and the machine."""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import subprocess
from pathlib import Path

from benchmarks import environment


def test_environment_names_the_commit_versions_and_machine(tmp_path: Path) -> None:
    path = environment.write_env(tmp_path)
    env = json.loads(path.read_text())
    head = subprocess.run(
        ["git", "-C", str(environment.ROOT), "rev-parse", "HEAD"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert env["commit"] == head
    assert env["versions"]["python"] == platform.python_version()
    for name in environment.PACKAGES:
        assert env["versions"][name] == importlib.metadata.version(name)
    machine = env["machine"]
    assert machine["cores"] == len(os.sched_getaffinity(0)) and machine["cores_present"] >= 1
    assert machine["memory_gib"] > 0 and machine["cpu_model"]
