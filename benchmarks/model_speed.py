"""Cost of the collaborative detector: training step, inference, peak memory, data loading.

    python benchmarks/model_speed.py DATAROOT [--steps 4] [--warmup 1] [--passes 2] [--threads 2]
                                     [--device cpu] [--set model.grid.width_m=352 ...]
                                     [--only no_collab:1:0 ...] [--loader-workers 0 2]
                                     [--omp-wait-policy inherit] [--json OUT.json]

For ``no_collab`` and Where2comm at 1, 2 and 3 rounds (the full budget and a 1 % budget; or the
``--only METHOD:ROUNDS:BUDGET`` ones), each configuration of the run config that the ``--set``
overrides make (``model.config.resolve_run_config``, e.g. the grid keys) in fresh subprocesses (``--passes`` of them, interleaved with the other
configurations), so that its peak RSS is its own:

- training step time per collaborative sample: ``model.training.train.train_step`` (forward + backward +
  gradient clipping + AdamW + schedule) at the configuration's rounds and budget, on one sample
  of every agent (batch size 1, the default): median and minimum of the
  ``--steps`` steps after ``--warmup`` of every pass; the samples are decoded beforehand, so
  the loader is not timed;
- inference time per agent: encode + ``model.scoring.infer.detect`` (collaborate, then the
  post-processing of the last round: peaks and rotated NMS; late fusion's box exchange), in
  ``torch.inference_mode``, divided by the number of agents;
- peak RSS of the training and of the inference process (``ru_maxrss``; on CUDA, the peak
  allocated GPU memory as well);
- DataLoader throughput (samples/s with 0 and 2 workers, steady state over a sampler that
  repeats the split, and the time to the first batch) against the step throughput.

``--omp-wait-policy`` sets ``OMP_WAIT_POLICY`` for every measuring process (``passive``, as
``cpuav`` sets it; ``active``; ``unset``, GNU OpenMP's own spin-then-sleep; ``inherit``, the
default: this process's environment), so that runs in turn compare the policies.

The step time is measured as wall time (``time.perf_counter``) and CPU time of the process
(``time.process_time``); the load average during the run is printed, because on a shared
machine the wall time is only as good as the machine's idleness (the minimum is then the
better estimate of the cost itself).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from devkit.torch_dataset import CollabDetectionDataset, collate
from model.config import RunConfig, resolve_run_config
from model.encoding.inputs import batch_inputs
from model.methods.registry import build_detector, plan_for_budget
from model.runtime.data import EncoderFeatures, dataset_config
from model.scoring.infer import detect
from model.training.train import build_state, train_step

#: (method, rounds, budget fraction) of every measured configuration.
CONFIGS = (
    *(("no_collab", r, 0.0) for r in (1, 2, 3)),
    *(("where2comm", r, b) for b in (1.0, 0.01) for r in (1, 2, 3)),
)
#: DataLoader worker counts to measure.
LOADER_WORKERS = (0, 2)
#: Decoded samples kept in memory for the training steps (cycled).
PRELOADED = 4
STEP_GOAL = 1.3
#: ``--omp-wait-policy`` values: this environment's, GNU OpenMP's own default, or one policy.
OMP_POLICIES = ("inherit", "unset", "passive", "active")
LOADER_GOAL = 1.5


@dataclass(frozen=True)
class Spec:
    """One measurement, run in its own process."""

    kind: str  # "train", "infer" or "loader"
    data: str
    method: str = "where2comm"
    rounds: int = 1
    budget: float = 1.0
    steps: int = 5
    warmup: int = 2
    threads: int = 2
    device: str = "cpu"
    workers: int = 0
    loader_samples: int = 24
    overrides: tuple[str, ...] = ()
    omp_wait_policy: str = "inherit"


# --------------------------------------------------------------------------- measurements
def _peak_rss_mib() -> float:
    """Peak resident set of this process in MiB (Linux reports ``ru_maxrss`` in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _setup(spec: Spec) -> tuple[RunConfig, CollabDetectionDataset, torch.device]:
    torch.set_num_threads(spec.threads)
    torch.manual_seed(0)
    base = resolve_run_config(overrides=spec.overrides)
    cfg = replace(base, model=replace(base.model, method=spec.method))
    dataset = CollabDetectionDataset(spec.data, None, dataset_config(cfg))
    return cfg, dataset, torch.device(spec.device)


def _gpu_fields(device: torch.device) -> dict[str, Any]:
    if device.type != "cuda":
        return {}
    return {
        "gpu": torch.cuda.get_device_name(device),
        "gpu_peak_mib": torch.cuda.max_memory_allocated(device) / 2**20,
    }


def measure_train(spec: Spec) -> dict[str, Any]:
    """Median wall and CPU seconds of one training step on pre-loaded samples."""
    cfg, dataset, device = _setup(spec)
    batches = [collate([dataset[i % len(dataset)]]) for i in range(PRELOADED)]
    state = build_state(cfg, device, EncoderFeatures())
    state.objective.train()
    plan = plan_for_budget(state.objective.detector, spec.budget, spec.rounds)
    walls, cpus = [], []
    for step, batch in zip(range(spec.warmup + spec.steps), itertools.cycle(batches)):
        _sync(device)
        wall, cpu = time.perf_counter(), time.process_time()
        train_step(state, state.objective, batch, cfg, device, plan)
        _sync(device)
        if step >= spec.warmup:
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
    batch_size = len(batches[0]["images"])
    return {
        "agents": int(batches[0]["images"].shape[1]),
        "cells_per_round": list(plan.cells_per_round),
        "step_walls_s": [t / batch_size for t in walls],
        "step_cpus_s": [t / batch_size for t in cpus],
        "train_rss_mib": _peak_rss_mib(),
        **_gpu_fields(device),
    }


def measure_infer(spec: Spec) -> dict[str, Any]:
    """Seconds per agent of encode + :func:`model.scoring.infer.detect`."""
    cfg, dataset, device = _setup(spec)
    samples = [batch_inputs(collate([dataset[i % len(dataset)]]))[0] for i in range(PRELOADED)]
    detector = build_detector(cfg.model).to(device).eval()
    plan = plan_for_budget(detector, spec.budget, spec.rounds)
    head = cfg.model.head
    times = []
    with torch.inference_mode():
        for step, sample in zip(range(spec.warmup + spec.steps), itertools.cycle(samples)):
            sample = sample.to(device)
            _sync(device)
            start = time.perf_counter()
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda"):
                detect(detector, detector.encode(sample), sample.ego2global, plan, head)
            _sync(device)
            if step >= spec.warmup:
                times.append((time.perf_counter() - start) / sample.num_agents)
    return {
        "infer_s_per_agent": times,
        "infer_rss_mib": _peak_rss_mib(),
        **_gpu_fields(device),
    }


def measure_loader(spec: Spec) -> dict[str, Any]:
    """Steady-state samples/s of the training DataLoader (batch size 1, ``collate``) over a
    sampler that repeats the split, and the seconds to its first batch (worker start-up)."""
    _, dataset, _ = _setup(spec)
    order = [i % len(dataset) for i in range(spec.loader_samples + 1)]
    loader = DataLoader(
        dataset, batch_size=1, sampler=order, collate_fn=collate, num_workers=spec.workers
    )
    start = time.perf_counter()
    batches = iter(loader)
    next(batches)
    first = time.perf_counter()
    count = sum(1 for _ in batches)
    end = time.perf_counter()
    return {
        "workers": spec.workers,
        "samples_per_s": count / (end - first),
        "first_batch_s": first - start,
        "loader_rss_mib": _peak_rss_mib(),
    }


MEASURES = {"train": measure_train, "infer": measure_infer, "loader": measure_loader}


def run_isolated(spec: Spec) -> dict[str, Any]:
    """``spec`` measured in a fresh Python process (its result is the last stdout line)."""
    env = dict(os.environ)
    if spec.omp_wait_policy == "unset":
        env.pop("OMP_WAIT_POLICY", None)
    elif spec.omp_wait_policy != "inherit":
        env["OMP_WAIT_POLICY"] = spec.omp_wait_policy.upper()
    out = subprocess.run(
        [sys.executable, __file__, "--worker", json.dumps(asdict(spec))],
        check=True,
        env=env,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def pooled(passes: list[dict[str, Any]]) -> dict[str, Any]:
    """One configuration's passes merged: timings pooled (median and minimum), peaks maxed."""
    walls = [t for p in passes for t in p["step_walls_s"]]
    cpus = [t for p in passes for t in p["step_cpus_s"]]
    infer = [t for p in passes for t in p["infer_s_per_agent"]]
    merged = {
        "agents": passes[0]["agents"],
        "cells_per_round": passes[0]["cells_per_round"],
        "step_s": statistics.median(walls),
        "step_min_s": min(walls),
        "step_cpu_s": statistics.median(cpus),
        "infer_ms_per_agent": 1e3 * statistics.median(infer),
        "train_rss_mib": max(p["train_rss_mib"] for p in passes),
        "infer_rss_mib": max(p["infer_rss_mib"] for p in passes),
        "passes": passes,
    }
    for key in ("gpu", "gpu_peak_mib"):
        if key in passes[0]:
            merged[key] = passes[0][key] if key == "gpu" else max(p[key] for p in passes)
    return merged


# --------------------------------------------------------------------------- report
def _label(method: str, budget: float) -> str:
    return "no_collab" if method == "no_collab" else f"{method}, budget {budget:.0%}"


def _worst_ratio(rows: list[dict[str, Any]], key: str) -> tuple[float, int, float]:
    """(largest Where2comm / no_collab ratio of ``key`` at the same rounds, rounds, budget)."""
    reference = {r["rounds"]: r for r in rows if r["method"] == "no_collab"}
    return max(
        (r[key] / reference[r["rounds"]][key], r["rounds"], r["budget"])
        for r in rows
        if r["method"] == "where2comm" and r["rounds"] in reference
    )


def markdown(rows: list[dict[str, Any]], loaders: list[dict[str, Any]]) -> str:
    """The results as Markdown tables."""
    reference = {r["rounds"]: r for r in rows if r["method"] == "no_collab"}
    lines = [
        "| method | rounds | cells/round | step s/sample: median | min | CPU s | samples/s "
        "| ×no_collab same rounds: median | min | ×no_collab 1 round | inference ms/agent "
        "| peak RSS MiB: train | inference |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        same, one = reference.get(r["rounds"]), reference.get(1)
        ratios = [
            f"{r[k] / ref[k]:.2f}" if ref else "–"
            for ref, k in ((same, "step_s"), (same, "step_min_s"), (one, "step_s"))
        ]
        cells = "/".join(str(c) for c in r["cells_per_round"])
        lines.append(
            f"| {_label(r['method'], r['budget'])} | {r['rounds']} | {cells} "
            f"| {r['step_s']:.2f} | {r['step_min_s']:.2f} | {r['step_cpu_s']:.2f} "
            f"| {1 / r['step_s']:.3f} | {' | '.join(ratios)} | {r['infer_ms_per_agent']:.0f} "
            f"| {r['train_rss_mib']:.0f} | {r['infer_rss_mib']:.0f} |"
        )
    if not loaders or {r["method"] for r in rows} != {"no_collab", "where2comm"}:
        return "\n".join(lines)  # a subset (--only, no loader): no goals to judge
    fastest = max(1 / r["step_s"] for r in rows)  # samples/s of the cheapest configuration
    lines += [
        "",
        "| DataLoader workers | samples/s | first batch s | × fastest step throughput "
        "| peak RSS MiB (main process) |",
        "|---:|---:|---:|---:|---:|",
    ]
    for lo in loaders:
        lines.append(
            f"| {lo['workers']} | {lo['samples_per_s']:.1f} | {lo['first_batch_s']:.2f} "
            f"| {lo['samples_per_s'] / fastest:.0f} | {lo['loader_rss_mib']:.0f} |"
        )
    median, best = _worst_ratio(rows, "step_s"), _worst_ratio(rows, "step_min_s")
    loader = min(lo["samples_per_s"] for lo in loaders) / fastest
    lines += [
        "",
        f"Goals: Where2comm ≤ {STEP_GOAL}× the no_collab step at the same rounds: worst "
        f"{median[0]:.2f} on medians ({median[1]} rounds, budget {median[2]:.0%}), "
        f"{best[0]:.2f} on minima ({best[1]} rounds, budget {best[2]:.0%}) — "
        f"{'met' if max(median[0], best[0]) <= STEP_GOAL else 'missed'}; DataLoader ≥ "
        f"{LOADER_GOAL}× the fastest step throughput: {loader:.0f}× — "
        f"{'met' if loader >= LOADER_GOAL else 'missed'}.",
    ]
    return "\n".join(lines)


def _config_arg(text: str) -> tuple[str, int, float]:
    """``METHOD:ROUNDS:BUDGET`` of ``--only``."""
    try:
        method, rounds, budget = text.split(":")
        return method, int(rounds), float(budget)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected METHOD:ROUNDS:BUDGET, got {text!r}") from error


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", help="DATAROOT of a generated dataset")
    parser.add_argument("--steps", type=int, default=4, help="timed steps per pass")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps first, per pass")
    parser.add_argument("--passes", type=int, default=2, help="fresh processes per configuration")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--loader-samples", type=int, default=24, help="samples per loader run")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument(
        "--omp-wait-policy",
        choices=OMP_POLICIES,
        default="inherit",
        help="OMP_WAIT_POLICY of the measuring processes (default: this environment's)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="run-config override (repeatable)",
    )
    parser.add_argument(
        "--only",
        action="append",
        default=None,
        type=_config_arg,
        metavar="METHOD:ROUNDS:BUDGET",
        help="measure only these (repeatable)",
    )
    parser.add_argument(
        "--loader-workers",
        type=int,
        nargs="*",
        default=list(LOADER_WORKERS),
        help="DataLoader worker counts to measure (none: skip the loader)",
    )
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker is not None:
        spec = Spec(**json.loads(args.worker))
        print(json.dumps(MEASURES[spec.kind](spec)))
        return 0
    if args.data is None:
        parser.error("DATAROOT is required")
    resolve_run_config(overrides=args.overrides)  # a bad key fails here, before any work
    common = {
        "data": args.data,
        "steps": args.steps,
        "warmup": args.warmup,
        "threads": args.threads,
        "device": args.device,
        "overrides": tuple(args.overrides),
        "omp_wait_policy": args.omp_wait_policy,
    }
    configs = args.only or CONFIGS
    specs = [Spec("train", method=m, rounds=r, budget=b, **common) for m, r, b in configs]
    passes: list[list[dict[str, Any]]] = [[] for _ in specs]
    for index in range(args.passes):  # interleaved, so that a busy spell hits every config
        for spec, done in zip(specs, passes, strict=True):
            result = run_isolated(spec) | run_isolated(replace(spec, kind="infer"))
            done.append(result | {"load_avg_1min": os.getloadavg()[0]})
            label = f"{_label(spec.method, spec.budget)}, {spec.rounds} rounds"
            print(f"pass {index + 1}/{args.passes}: measured {label}", file=sys.stderr)
    rows = [
        {"method": s.method, "rounds": s.rounds, "budget": s.budget, **pooled(p)}
        for s, p in zip(specs, passes, strict=True)
    ]
    loaders = [
        run_isolated(Spec("loader", workers=w, loader_samples=args.loader_samples, **common))
        for w in args.loader_workers
    ]
    loads = [p["load_avg_1min"] for done in passes for p in done]
    machine = (
        f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{args.threads} threads, device {args.device}; {args.passes} passes × {args.steps} "
        f"steps after {args.warmup} warm-up; 1-min load average {min(loads):.1f}–{max(loads):.1f}"
        + (f"; overrides {' '.join(args.overrides)}" if args.overrides else "")
        + f"; OMP_WAIT_POLICY {args.omp_wait_policy}"
    )
    print(f"{machine}\n")
    print(markdown(rows, loaders))
    if args.json is not None:
        args.json.write_text(
            json.dumps({"machine": machine, "configs": rows, "loaders": loaders}, indent=1) + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
