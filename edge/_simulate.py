"""The camera sees what the planner flew: replay a ``flight`` run or ``flight run`` logs.

:func:`replay_frames` turns trajectories sampled at the simulator's step (or at the runners'
ticks) into positions at the camera's frame times (linear interpolation, the last position
held afterwards). :func:`simulate` flies :func:`flight.sim.simulate_run` with the positioning
policy and with the straight baseline, renders every frame, runs the receiver and tallies the
data each drone delivered: where drones overlap in the image, the detector sees one blob (or
none) and the panels' symbols mix, so overlap costs data.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge._measure import DroneTally, run_scene
from edge._render import RenderSettings, camera_at
from edge._transmit import PanelTransmitter
from flight.camera import Camera
from flight.scenario import Scenario
from flight.sim import POLICIES, Policy, simulate_run
from led_tx import CellLayout, Keying, Modulation, PanelLayout, choose_cell_layout, make_modulator

FloatArray = npt.NDArray[np.float64]


class ReplayError(ValueError):
    """A trajectory or log that cannot be replayed, with the reason."""


def replay_frames(
    times_s: npt.ArrayLike, positions: npt.ArrayLike, fps: float, hold_s: float = 0.0
) -> FloatArray:
    """Positions (T, N, 3) sampled at ``times_s`` (T,) to positions at ``k / fps`` (F, N, 3)."""
    t = np.asarray(times_s, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    if t.ndim != 1 or p.ndim != 3 or p.shape[0] != t.shape[0] or p.shape[2] != 3 or len(t) < 1:
        raise ReplayError(
            f"need times (T,) and positions (T, N, 3) with T >= 1, got {t.shape} and {p.shape}"
        )
    if np.any(np.diff(t) <= 0):
        raise ReplayError("trajectory times must increase strictly")
    t = t - t[0]
    frames = int(math.floor((t[-1] + hold_s) * fps)) + 1
    ft = np.arange(frames) / fps
    out = np.empty((frames, p.shape[1], 3))
    for i in range(p.shape[1]):
        for c in range(3):
            out[:, i, c] = np.interp(ft, t, p[:, i, c])
    return out


def positions_from_logs(  # noqa: C901 - one pass over log lines; each branch is one kind of malformed line
    paths: Sequence[Path],
) -> tuple[FloatArray, FloatArray, list[int], int]:
    """Trajectories from ``flight run --log`` files (docs/runner.md): one drone per file or
    several; ticks of the ``fly``/``hold`` phases with a position, by the ``mono`` clock,
    resampled every 50 ms. Returns (times, positions (T, N, 3), drone ids, malformed lines).

    Malformed lines (not JSON, or a tick without drone, mono or a 3-number position) are
    skipped and counted; other phases and the summary line are not data and are ignored.
    """
    series: dict[int, list[tuple[float, list[float]]]] = {}
    bad = 0
    for path in paths:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise ReplayError(f"cannot read log {str(path)!r}: {e.strerror}") from None
        for line in text.splitlines():
            try:
                if not line.strip():
                    continue
                rec = json.loads(line)
                if rec.get("kind") == "summary" or rec.get("phase") not in ("fly", "hold"):
                    continue
                if rec.get("own") is None:
                    continue  # the runner had no position at that tick
                pos = [float(v) for v in rec["own"]["pos"]]
                if not all(math.isfinite(v) for v in pos):
                    raise ValueError
                if len(pos) != 3:
                    raise ValueError
                series.setdefault(int(rec["drone"]), []).append((float(rec["mono"]), pos))
            except (ValueError, KeyError, TypeError, AttributeError):
                bad += 1
    if not series:
        raise ReplayError(
            f"no fly/hold ticks with a position in {[str(p) for p in paths]} "
            f"({bad} malformed lines skipped)"
        )
    ids = sorted(series)
    t0 = min(s[0][0] for s in series.values())
    t1 = max(s[-1][0] for s in series.values())
    grid = np.arange(t0, t1 + 1e-9, 0.05)
    out = np.empty((len(grid), len(ids), 3))
    for j, i in enumerate(ids):
        ticks = sorted(series[i])
        tt = np.array([a for a, _ in ticks])
        pp = np.array([b for _, b in ticks])
        for c in range(3):
            out[:, j, c] = np.interp(grid, tt, pp[:, c])
    return grid, out, ids, bad


def _layout_by_distance(
    positions: FloatArray, fps: float, index: int, focal_px: float, layout: PanelLayout
) -> Callable[[float], CellLayout]:
    def choose(t_s: float) -> CellLayout:
        k = min(max(int(t_s * fps), 0), positions.shape[0] - 1)
        d = float(np.linalg.norm(positions[k, index]))
        return choose_cell_layout(max(d, 0.1), focal_px, layout)

    return choose


def receive_trajectories(
    camera: Camera,
    positions: FloatArray,
    drone_ids: Sequence[int],
    keying: Keying = Keying.COLOUR,
    size: tuple[int, int] | None = None,
    message_bytes: int = 8,
    seed: int = 0,
    modulation: Modulation = Modulation.NRZ,
) -> list[DroneTally]:
    """Render (F, N, 3) positions at 60 fps, every drone sending messages, and receive them.

    Each drone's transmitter picks the cell layout for its distance before each message,
    with the focal length of the camera filming (at ``size``): what that camera resolves.
    """
    layout = PanelLayout()
    render_cam = camera_at(camera, *size) if size is not None else camera
    focal = render_cam.intrinsics.fx_px
    txs = [
        PanelTransmitter(
            drone_id,
            make_modulator(modulation, layout, CellLayout.WHOLE, keying),
            _layout_by_distance(positions, 60.0, i, focal, layout),
            message_bytes=message_bytes,
            seed=seed * 1000 + i,
        )
        for i, drone_id in enumerate(drone_ids)
    ]
    return run_scene(render_cam, positions, txs, keying, RenderSettings(seed=seed))


def summarise(tallies: list[DroneTally], fps: float, policy: str) -> dict[str, object]:
    """The ``edge simulate`` metrics of one run, or of several runs' tallies pooled."""
    drone_seconds = sum(t.seconds for t in tallies)
    frames = int(round(sum(t.seconds for t in {t.run: t for t in tallies}.values()) * fps))
    in_view = sum(t.frames_in_view for t in tallies)
    compared = sum(t.bits_compared for t in tallies)
    bins: dict[int, list[float]] = {}
    for t in tallies:
        for key, vals in t.bins.items():
            acc = bins.setdefault(key, [0, 0, 0, 0, 0])
            for j, v in enumerate(vals):
                acc[j] += v
    rows = [
        {
            "distance_m": [key, key + 10],
            "drone_frames": int(v[0]),
            "detection_rate": v[1] / v[0] if v[0] else None,
            "ber": v[3] / v[2] if v[2] else None,
            "goodput_bps_per_drone": v[4] / (v[0] / fps) if v[0] else None,
        }
        for key, v in sorted(bins.items())
    ]
    return {
        "policy": policy,
        "drones": len({t.drone_id for t in tallies}),
        "runs": len({t.run for t in tallies}),
        "frames": frames,
        "seconds": frames / fps,
        "detection_rate": sum(t.frames_detected for t in tallies) / in_view if in_view else None,
        "ber": sum(t.bit_errors for t in tallies) / compared if compared else None,
        "goodput_bps_per_drone": (
            sum(t.good_bits for t in tallies) / drone_seconds if drone_seconds else 0.0
        ),
        "messages_sent": sum(t.messages_sent for t in tallies),
        "messages_received": sum(t.messages_received for t in tallies),
        "overlap_fraction": sum(t.overlap_frames for t in tallies) / in_view if in_view else 0.0,
        "per_drone": [
            {
                "run": t.run,
                "drone_id": t.drone_id,
                "goodput_bps": t.good_bits / t.seconds if t.seconds else 0.0,
                "messages_sent": t.messages_sent,
                "messages_received": t.messages_received,
                "detection_rate": t.detection_rate,
                "overlap_fraction": t.overlap_frames / t.frames_in_view if t.frames_in_view else 0,
            }
            for t in tallies
        ],
        "per_distance": rows,
    }


def simulate(  # noqa: PLR0913 - the simulation's knobs, all keyword defaults a CLI maps one to one
    scenario: Scenario,
    drone_counts: Sequence[int],
    policies: Sequence[Policy] = POLICIES,
    seed: int = 0,
    keying: Keying = Keying.COLOUR,
    size: tuple[int, int] | None = None,
    hold_s: float = 2.0,
    message_bytes: int = 8,
    runs: int = 1,
    progress: Callable[[str], None] | None = None,
    modulation: Modulation = Modulation.NRZ,
) -> list[dict[str, object]]:
    """Fly, film and receive ``scenario`` for each drone count and policy, ``runs`` seeds
    from ``seed`` each (the same draws of starts and destinations for both policies); one
    pooled summary per drone count and policy."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs!r}")
    out = []
    for n in drone_counts:
        sc = dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, drones=n))
        for policy in policies:
            pooled: list[DroneTally] = []
            planner_overlaps = 0
            for run_seed in range(seed, seed + runs):
                run = simulate_run(sc, run_seed, policy)
                positions = replay_frames(run.times, run.positions, 60.0, hold_s)
                ids = [d.drone_id for d in run.drones]
                tallies = receive_trajectories(
                    sc.camera, positions, ids, keying, size, message_bytes, run_seed, modulation
                )
                for t in tallies:
                    t.run = run_seed
                pooled.extend(tallies)
                planner_overlaps += run.overlap_frames
            summary = summarise(pooled, 60.0, policy)
            summary["overlap_steps_planner"] = planner_overlaps
            out.append(summary)
            if progress is not None:
                progress(
                    f"{n} drones, {policy}, {runs} runs: "
                    f"{summary['goodput_bps_per_drone']:.1f} bit/s per drone, detection "
                    f"{summary['detection_rate']:.3f}, overlap {summary['overlap_fraction']:.3f}"
                )
    return out
