"""The planner of this checkout against another checkout's, tick by tick in one process.

    .venv/bin/python benchmarks/planner_ab.py --before /path/to/other/checkout --json out.json

For a change that must keep the planner's results and not slow it down (a restructuring):
loads ``flight/planner.py`` of ``--before`` beside this checkout's (both on this checkout's
``flight`` package and C kernels), checks on ``benchmarks/planner_tick.py``'s random swarms
(``--drones``, ``--geometry``) that both give equal results with the C kernels and with numpy
alone, then times one ``plan_swarm`` tick of each, interleaved tick by tick (so both see the
same load, each first in turn), pinned to one core; medians of wall time and of the
thread's CPU time. Prints and writes the medians; the exit code is 1 if the
results differ. Not a timed test.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from types import ModuleType  # noqa: E402
from typing import Any  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

import flight.planner as after  # noqa: E402
from benchmarks.planner_tick import PARAMS, camera_for, random_swarm  # noqa: E402
from flight.planner import PlannerMemory  # noqa: E402


def _load_before(checkout: Path) -> ModuleType:
    path = checkout / "flight" / "planner.py"
    if not path.is_file():
        raise SystemExit(f"--before must be a checkout holding flight/planner.py; {path} is not")
    spec = importlib.util.spec_from_file_location("planner_before", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _plain(results: list[Any]) -> list[tuple[Any, ...]]:
    """The results as plain values: the two modules' classes (Reason, Rule, PlannerMemory) are
    distinct objects, so their instances never compare equal across modules."""
    return [
        (cmd.velocity, cmd.mode, str(cmd.reason.rule), cmd.reason.opponent, cmd.reason.detail,
         mem.wait_started, mem.forced_detour, mem.detour_side, mem.detour_opponent)
        for cmd, mem in results
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", type=Path, required=True, help="the other checkout")
    ap.add_argument("--drones", type=int, nargs="+", default=[8, 64, 256])
    ap.add_argument("--geometry", choices=["image", "volume"], default="image")
    ap.add_argument("--repeats", type=int, default=41, help="ticks of each per N (median)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args(argv)
    before = _load_before(args.before)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    rng = np.random.default_rng(args.seed)
    rows: list[dict[str, Any]] = []
    same = True
    for n in args.drones:
        states = random_swarm(n, rng, args.geometry)
        cam = camera_for(n, args.geometry)
        memories = [PlannerMemory()] * n
        for backend in ("numpy", "c"):
            before.use_kernels(backend)
            after.use_kernels(backend)
            equal = _plain(before.plan_swarm(states, cam, PARAMS, memories, 0.0)) == _plain(
                after.plan_swarm(states, cam, PARAMS, memories, 0.0)
            )
            same &= equal
            print(f"N={n} {backend}: results {'equal' if equal else 'DIFFER'}")
        wall: dict[str, list[float]] = {"before": [], "after": []}
        cpu: dict[str, list[float]] = {"before": [], "after": []}
        pair = [("before", before), ("after", after)]
        for i in range(args.repeats):
            # Each first in turn; the CPU time of this thread counts less of the others' load.
            for name, module in pair if i % 2 == 0 else pair[::-1]:
                c0, t0 = time.thread_time(), time.perf_counter()
                module.plan_swarm(states, cam, PARAMS, memories, 0.0)
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.thread_time() - c0)
        row = {"drones": n}
        for name in ("before", "after"):
            row[f"{name}_ms"] = statistics.median(wall[name]) * 1e3
            row[f"{name}_cpu_ms"] = statistics.median(cpu[name]) * 1e3
        rows.append(row)
        print(f"N={n}: before {row['before_ms']:.3f} ms ({row['before_cpu_ms']:.3f} CPU), "
              f"after {row['after_ms']:.3f} ms ({row['after_cpu_ms']:.3f} CPU); medians of "
              f"{args.repeats}, C kernels")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json_path:
        out = {"before": str(args.before), "geometry": args.geometry, "repeats": args.repeats,
               "results_equal": same, "load_average": list(load), "rows": rows}
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
