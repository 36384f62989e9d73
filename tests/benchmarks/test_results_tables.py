"""benchmarks/results_tables.py: the command rewrites a Markdown file's stale tables, then
finds none stale (the tables themselves: tests/model/results/test_doc_tables.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from benchmarks.environment import ROOT
from model.results import doc_tables as dt

ROW = {
    "method": "no_collab",
    "budget": 1.0,
    "rounds": 1,
    "smoothing": True,
    "selection": "topk",
    "threshold": None,
    "loc_noise_m": 0.0,
    "paper_log2_bytes": 0.0,
    "honest_bytes": 0.0,
    "ap30": 0.5,
    "ap50": 0.3627,
    "ap70": 0.0836,
    "num_frames": 4,
    "num_gt": 40,
}


def test_the_command_rewrites_then_checks(tmp_path: Path) -> None:
    results = tmp_path / "results"
    results.mkdir()
    (results / dt.RESULTS).write_text(json.dumps({"rows": [ROW]}))
    (results / dt.TIMINGS).write_text(json.dumps({"train": 12.0}))
    (results / dt.ENV).write_text(json.dumps({"commit": "abc", "versions": {}, "machine": {}}))
    page = tmp_path / "page.md"
    page.write_text("<!-- generated:begin table3 from=results -->\n<!-- generated:end table3 -->\n")
    command = [
        sys.executable,
        "-m",
        "benchmarks.results_tables",
        str(page),
        "--root",
        str(tmp_path),
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    check = subprocess.run([*command, "--check"], capture_output=True, text=True, env=env)
    assert check.returncode == 1 and "stale block table3 from=results" in check.stderr
    assert subprocess.run(command, env=env).returncode == 0
    assert "| no_collab | – | – | 1 | 1 | 0.00 | – | 36.27 | – | 8.36 |" in page.read_text()
    assert subprocess.run([*command, "--check"], env=env).returncode == 0
    page.write_text("<!-- generated:begin nosuch from=results -->\n<!-- generated:end nosuch -->\n")
    broken = subprocess.run([*command, "--check"], capture_output=True, text=True, env=env)
    assert broken.returncode == 2 and "unknown table 'nosuch'" in broken.stderr
