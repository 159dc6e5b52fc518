"""One planning tick for the whole swarm: the vectorised planner against the scalar oracle.

    .venv/bin/python benchmarks/planner_tick.py --json out.json

For N = 8, 64, 256, 1024 drones (``--drones``) it builds a random swarm, every drone cruising
at 1 m/s toward a random destination, and times one tick: ``plan_swarm`` for all N drones
(each drone's step, all peers seen). In the same run it times the scalar oracle of
``tests/core/oracle.py``: per drone, Python loops over the peers doing the same look-ahead
conflict test (straight path sampled over the horizon against each peer's two predicted
motions, disk test of eq. 9 with margin). The oracle only detects conflicts; the planner also
decides and searches detours, so the speedup understates the gap.

How the paper's 8-drone scenario grows to N (``--geometry``): ``image`` (the default) scales
the paper's box and the camera's range by sqrt(N / 8) in every direction, so the camera sees
the same picture with more, smaller drones and each drone has as many image neighbours as in
the paper; ``volume`` keeps the paper's 3-D density, a box scaled by (N / 8)^(1/3) from 6.5 m
in front of the camera, where the image gets more crowded as N grows (deeper boxes put more
drones on each line of sight). As in ``flight simulate``, starts and destinations are redrawn
until detectable and until no two overlap in the image. The "modes" column shows how many
drones cruise, detour or wait in the timed tick.

Medians over ``--repeats`` ticks (fewer, but at least 3, where one tick takes long) for the
planner and ``--oracle-repeats`` for the oracle (1 above ``--oracle-full-max``).
The process is pinned to one core with BLAS threads at 1, so the figure is one core's.
``vectorised_ms`` is the planner as installed (with its C kernels, ``flight/_kernels.c``);
``numpy_only_ms`` is the same planner with the numpy code alone
(``flight.planner.use_kernels("numpy")``), timed tick by tick interleaved with it in the
same run. The two give identical results (checked here before timing).
For N above ``--oracle-full-max`` (256) the oracle is timed on ``--oracle-rows`` planning
drones, each against all N - 1 peers, and scaled by N / rows (its cost is exactly linear in
the planning drones); the JSON says so in ``oracle_rows``.

The JSON file holds ``{"drones": [...], "vectorised_ms": [...], "oracle_ms": [...],
"speedup": [...]}`` plus ``numpy_only_ms``, ``kernels``, ``oracle_rows``, ``repeats`` and the
machine.
"""

from __future__ import annotations

import os

# One core: numpy must not spread the work over BLAS threads (set before numpy loads).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from flight import DroneState, Mode, Vec3  # noqa: E402
from flight.camera import Camera, DetectableRange, image_radius  # noqa: E402
from flight.planner import (  # noqa: E402
    PlannerMemory,
    PlannerParams,
    kernels_backend,
    plan_swarm,
    use_kernels,
)
from tests.core.oracle import ScalarDrone, planner_conflicts  # noqa: E402

CAMERA = Camera(detectable=DetectableRange.explicit(2.0, 100.0))
PARAMS = PlannerParams().validate()


def camera_for(n: int, geometry: str) -> Camera:
    if geometry == "image":
        s = math.sqrt(n / 8)
        return Camera(detectable=DetectableRange.explicit(2.0 * s, 40.0 * s))
    return CAMERA


def random_swarm(n: int, rng: np.random.Generator, geometry: str = "image") -> list[DroneState]:
    """N drones cruising toward random destinations, as crowded as the paper's 8.

    ``image``: the paper's box (and the camera's range) scaled by sqrt(N / 8) in every
    direction. Image positions keep their distribution while each drone's image shrinks by
    that factor, so each drone has as many image neighbours as in the paper's scenario: the
    same picture with more, smaller drones. ``volume``: the paper's 3-D density, a box
    scaled by (N / 8)^(1/3) from 6.5 m in front of the camera; the image gets more crowded as
    N grows (deeper boxes put more drones on each line of sight).
    """
    cam = camera_for(n, geometry)
    if geometry == "image":
        s = math.sqrt(n / 8)
        lo = np.array([-3.0 * s, 6.5 * s, 3.0 * s - cam.pose.height_m])
        hi = np.array([3.0 * s, 12.5 * s, 7.0 * s - cam.pose.height_m])
    else:
        s = (n / 8) ** (1 / 3)
        lo = np.array([-3.0 * s, 6.5, 3.0 - cam.pose.height_m])
        hi = np.array([3.0 * s, 6.5 + 6.0 * s, 3.0 + 4.0 * s - cam.pose.height_m])

    margin = 2 * PARAMS.margin_px / CAMERA.intrinsics.fx_px

    def draw(k: int) -> np.ndarray:
        # Like flight.scenario.random_drones: detectable, and no two overlapping in the image.
        pts: list[np.ndarray] = []
        uv = np.empty((0, 2))
        rho = np.empty(0)
        while len(pts) < k:
            p = rng.uniform(lo, hi)
            if not cam.detectable_mask(p[None], PARAMS.drone_radius_m, PARAMS.silhouette)[0]:
                continue
            w = p[[0, 2]] / p[1]
            r = float(image_radius(p, PARAMS.drone_radius_m, PARAMS.silhouette))
            if len(pts) and (np.hypot(*(uv - w).T) <= rho + r + margin).any():
                continue
            pts.append(p)
            uv = np.vstack([uv, w])
            rho = np.append(rho, r)
        return np.array(pts)

    pos, dest = draw(n), draw(n)
    d = dest - pos
    vel = d / np.linalg.norm(d, axis=1, keepdims=True) * PARAMS.speed_mps
    return [
        DroneState(k + 1, 0, 0.0, _vec(pos[k]), _vec(vel[k]), _vec(dest[k]), Mode.CRUISE)
        for k in range(n)
    ]


def _vec(a: np.ndarray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


def time_vectorised(
    states: list[DroneState], repeats: int, cam: Camera
) -> tuple[float, float | None, dict[str, int]]:
    """Median ms of one ``plan_swarm`` tick with the C kernels and, interleaved tick by tick
    in the same run, with the numpy code alone (None where the C kernels are not built)."""
    memories = [PlannerMemory()] * len(states)
    backends = ["c", "numpy"] if kernels_backend() == "c" else ["numpy"]
    t0 = time.perf_counter()
    out = plan_swarm(states, cam, PARAMS, memories, 0.0)  # warm-up
    first = time.perf_counter() - t0
    for b in backends:  # the two give the same result; warm both up
        use_kernels(b)
        assert plan_swarm(states, cam, PARAMS, memories, 0.0) == out
    # Large swarms: keep this N to about 10 s, but never fewer than 3 ticks.
    repeats = max(3, min(repeats, int(10.0 / max(first * len(backends), 1e-9))))
    times: dict[str, list[float]] = {b: [] for b in backends}
    for _ in range(repeats):
        for b in backends:
            use_kernels(b)
            t0 = time.perf_counter()
            plan_swarm(states, cam, PARAMS, memories, 0.0)
            times[b].append(time.perf_counter() - t0)
    use_kernels(backends[0])
    modes: dict[str, int] = {}
    for cmd, _ in out:
        modes[cmd.mode.value] = modes.get(cmd.mode.value, 0) + 1
    main_ms = statistics.median(times[backends[0]]) * 1e3
    numpy_ms = statistics.median(times["numpy"]) * 1e3 if len(backends) == 2 else None
    return main_ms, numpy_ms, modes


def time_oracle(states: list[DroneState], repeats: int, rows: int | None) -> tuple[float, int]:
    """Median ms of the oracle's tick for all drones (scaled from ``rows`` planning drones)."""
    scalar = [ScalarDrone(s.drone_id, s.position, s.velocity, s.destination) for s in states]
    n = len(scalar)
    planning = n if rows is None else min(rows, n)
    kwargs = {
        "speed_mps": PARAMS.speed_mps,
        "drone_radius_m": PARAMS.drone_radius_m,
        "horizon_s": PARAMS.horizon_s,
        "horizon_samples": PARAMS.horizon_samples,
        "margin_px": PARAMS.margin_px,
        "fx_px": CAMERA.intrinsics.fx_px,
        "control_period_s": PARAMS.control_period_s,
        "stale_after_s": PARAMS.stale_after_s,
        "position_uncertainty_m": PARAMS.position_uncertainty_m,
        "silhouette": PARAMS.silhouette,
    }
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        # The same per-drone loop, for the first `planning` drones against everyone.
        planner_conflicts(scalar, planning=planning, **kwargs)  # type: ignore[arg-type]
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3 * n / planning, planning


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drones", type=int, nargs="+", default=[8, 64, 256, 1024])
    ap.add_argument("--repeats", type=int, default=21, help="vectorised ticks per N (median)")
    ap.add_argument("--oracle-repeats", type=int, default=3)
    ap.add_argument(
        "--oracle-full-max",
        type=int,
        default=256,
        help="largest N at which the oracle plans for every drone",
    )
    ap.add_argument(
        "--oracle-rows",
        type=int,
        default=64,
        help="planning drones the oracle times above --oracle-full-max",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--geometry",
        choices=("image", "volume"),
        default="image",
        help="how the paper's scenario grows with N (see the module docstring; default image)",
    )
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args(argv)
    if any(n < 2 for n in args.drones) or args.repeats < 1 or args.oracle_repeats < 1:
        ap.error("--drones must be >= 2 each; --repeats and --oracle-repeats >= 1")

    pinned = None
    if hasattr(os, "sched_setaffinity"):
        pinned = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {pinned})

    rng = np.random.default_rng(args.seed)
    result: dict[str, list[float] | list[int] | object] = {}
    drones, vec_ms, orc_ms, speedup, rows_used, modes_seen = [], [], [], [], [], []
    np_ms: list[float | None] = []
    backend = kernels_backend()
    print(
        f"planner tick, one core (cpu {pinned}), {platform.python_implementation()} "
        f"{platform.python_version()}, numpy {np.__version__}; planner kernels: {backend}"
    )
    print(
        f"{'drones':>7} {'vectorised ms':>14} {'numpy-only ms':>14} {'oracle ms':>12} "
        f"{'speedup':>8}  modes"
    )
    for n in args.drones:
        states = random_swarm(n, rng, args.geometry)
        v, v_np, modes = time_vectorised(states, args.repeats, camera_for(n, args.geometry))
        reps = args.oracle_repeats if n <= args.oracle_full_max else 1
        o, rows = time_oracle(states, reps, None if n <= args.oracle_full_max else args.oracle_rows)
        drones.append(n)
        vec_ms.append(round(v, 4))
        np_ms.append(None if v_np is None else round(v_np, 4))
        orc_ms.append(round(o, 3))
        speedup.append(round(o / v, 1))
        rows_used.append(rows)
        modes_seen.append(modes)
        note = "" if rows == n else f" (oracle on {rows} drones, scaled)"
        mode_text = ", ".join(f"{k} {c}" for k, c in sorted(modes.items()))
        np_text = "-" if v_np is None else f"{v_np:.3f}"
        print(
            f"{n:>7} {v:>14.3f} {np_text:>14} {o:>12.1f} {o / v:>8.1f}  {mode_text}{note}",
            flush=True,
        )
    result = {
        "drones": drones,
        "vectorised_ms": vec_ms,
        "numpy_only_ms": np_ms,
        "kernels": backend,
        "oracle_ms": orc_ms,
        "speedup": speedup,
        "oracle_rows": rows_used,
        "modes": modes_seen,
        "repeats": {"vectorised": args.repeats, "oracle": args.oracle_repeats},
        "seed": args.seed,
        "geometry": args.geometry,
        "cpu": pinned,
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"written to {args.json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
