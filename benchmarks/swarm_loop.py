"""The whole loop under load: N ``flight run`` processes, N simulated vehicles and Mosquitto on
this machine, flying the paper's scenario at 20 Hz.

    .venv/bin/python benchmarks/swarm_loop.py --drones 8 --json out/swarm_loop_8.json

Starts its own Mosquitto on a free loopback port, the built-in PX4-compatible simulator in a
process of its own (``sitl.SimSwarm``, on free UDP ports, noting when each setpoint reaches a
vehicle), one listening peer process on the broker, and one real ``flight run`` process per
drone (real MAVSDK, real MQTT). For N above 8 the paper's 6 m square is widened by sqrt(N / 8) so
that N detectable, non-overlapping starts and destinations exist. Measured over the window
from "every drone flies its plan" to "every drone holds at its destination" plus
``--hold-window`` seconds:

* ``setpoint_rate_hz``: offboard setpoints arriving at each vehicle per second (median over
  drones). This is what PX4's offboard watchdog sees; it includes MAVSDK's own repeats of the
  last setpoint (MAVSDK resends at 20 Hz when nothing new came);
* ``setpoint_gap_p99_ms``: 99th percentile of the gaps between setpoints at a vehicle, over
  all vehicles;
* ``control_rate_hz`` / ``control_gap_p99_ms``: the runners' own control ticks (their logs);
* ``state_latency_p50_ms`` / ``state_latency_p99_ms``: from a runner's ``publish`` call (its
  log records the wall time) to the arrival of that state at a subscriber on the broker
  (this process, one more peer); the same machine's clock at both ends;
* ``runner_cpu_percent``: CPU time of each runner process over the window, per cent of one
  core (median; max also given). The window's length follows the flights (7 to 21 s seen), and
  its share of the last drones' arrival varies with it, so the figure mixes those with the
  steady state; ``runner_cpu_steady_percent`` (median; max also given) is the CPU over the
  ``--steady-window`` seconds (10) right after the window, every drone holding its destination
  (no planning: a drone holds without the planner) and every runner still running (nan if one
  ended or a drone was not holding), a fixed length of one state only;
* the vehicles run ``--per-sim`` (default 4) to a simulator process: one process for many
  vehicles falls behind its own sockets under load and then flies PX4's offboard-loss failsafe;
* runners start one after another (each once the previous one's control loop runs), unless
  ``--no-stagger``: N Python start-ups at once starve the drones already flying on 2 cores;
* ``overlap_frames``: ground-truth samples (10 Hz) with any overlapping pair, over the whole
  run (from the first vehicle sample to the last, not only the measured window), among the
  drones in the air and not taking off; ``overlap_pairs`` says which drones, how many samples
  and when (seconds from the first sample); ``behind_camera_frames`` counts samples with a
  drone in the air at or behind the camera plane (out of the image); ``overlap_frames_in_window``
  is the old figure, the measured window only, all drones;
* ``arrived``: drones that ended within 0.5 m of their destinations (truth);
* ``hovered_drones``, ``hover_s_total`` / ``hover_s_max``: drones that hovered for safety (the
  runners' summaries: broker lost, peers not fresh, no fresh own state) and for how long;
  ``planner_wait_s_total``: time the planner held or waited (a peer in the way or stale);
  ``peer_age_max_s``: the oldest peer state any runner saw (transit time included);
* ``event_loop``: what the runners ran on (uvloop where installed, ``FLIGHT_EVENT_LOOP=asyncio``
  turns it off), and the load average before and after (the machine is shared).

Targets (issue 3, section 6): 20 Hz with p99 gap <= 75 ms, state latency p99 <= 10 ms, each
runner <= 5 % of a core. ``held_20hz`` says whether this run met the rate and gap targets.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import os
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import aiomqtt  # noqa: E402

from flight._run_cli import event_loop_name  # noqa: E402
from flight.frames import CameraFrame  # noqa: E402
from flight.overlap import overlap_matrix  # noqa: E402
from flight.runner import flight_params  # noqa: E402
from flight.scenario import DEFAULT_GEODETIC, Area, Scenario, random_drones  # noqa: E402
from sitl import Geodetic, InstanceSpec, SimSwarm  # noqa: E402
from tests.sitl._helpers import free_udp_ports  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return math.nan
    fields = stat[stat.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def last_phase(path: Path) -> str | None:
    """The phase of a runner's last complete tick record (its log lines grow with the peers)."""
    try:
        with path.open("rb") as handle:
            handle.seek(0, os.SEEK_END)
            handle.seek(max(0, handle.tell() - 65536))
            lines = handle.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines[1:] if len(lines) > 1 else lines):
        with contextlib.suppress(ValueError):
            record = json.loads(line)
            if "phase" in record:
                return str(record["phase"])
    return None


def pct(values: list[float] | np.ndarray, q: float) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, q)) if a.size else math.nan


class Broker:
    def __init__(self) -> None:
        self.dir = tempfile.TemporaryDirectory(prefix="swarm-loop-mqtt-")
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        conf = Path(self.dir.name, "mosquitto.conf")
        conf.write_text(f"listener {self.port} 127.0.0.1\nallow_anonymous true\n"
                        "persistence false\nmax_queued_messages 100000\n")  # fmt: skip
        self.log = Path(self.dir.name, "mosquitto.log").open("wb")  # noqa: SIM115 (closed in close())
        import subprocess

        self.proc = subprocess.Popen(["mosquitto", "-c", str(conf)], stdout=self.log,
                                     stderr=subprocess.STDOUT)  # fmt: skip
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", self.port), 0.2),
            ):
                return
            time.sleep(0.05)
        raise RuntimeError("mosquitto did not start")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(5)
        self.log.close()
        self.dir.cleanup()


def scenario_for(n: int) -> Scenario:
    scenario = Scenario()
    scenario = dataclasses.replace(scenario, planner=flight_params(scenario.planner, 20.0))
    if n > 8:
        s = math.sqrt(n / 8)
        a = scenario.area
        half = (a.x_m[1] - a.x_m[0]) / 2 * s
        depth = (a.y_m[1] - a.y_m[0]) * s
        scenario = dataclasses.replace(
            scenario, area=Area(x_m=(-half, half), y_m=(a.y_m[0], a.y_m[0] + depth),
                                height_m=a.height_m)
        )  # fmt: skip
    return scenario


async def run(args: argparse.Namespace) -> dict[str, Any]:  # noqa: C901 - one linear benchmark script: start, fly, measure, tear down
    n = args.drones
    load_before = round(os.getloadavg()[0], 2)
    scenario = scenario_for(n)
    drones = random_drones(scenario, n, np.random.default_rng(args.seed))
    pose = DEFAULT_GEODETIC
    frame = CameraFrame(pose)
    camera = scenario.camera
    ground = pose.alt_amsl_m - camera.pose.height_m
    spawns = [Geodetic(*frame.ground_below(d.start, ground)) for d in drones]
    ports = free_udp_ports(2 * n)
    specs = [InstanceSpec(k, spawns[k], ports[2 * k], ports[2 * k + 1]) for k in range(n)]
    broker = Broker()
    work = Path(tempfile.mkdtemp(prefix="swarm-loop-"))
    print(f"records in {work} (kept: --judge {work} judges them again)", flush=True)
    received: dict[tuple[int, int], float] = {}
    procs: list[asyncio.subprocess.Process] = []
    groups = [specs[i : i + args.per_sim] for i in range(0, n, args.per_sim)]
    sims: list[asyncio.subprocess.Process] = []
    sub = None
    try:
        # The vehicles run in processes of their own (PX4 instances are one process each;
        # --per-sim vehicles share one here).
        for g, group in enumerate(groups):
            spec_path = work / f"sim{g}.json"
            spec_path.write_text(json.dumps({
                "specs": [[s.index, s.start.lat_deg, s.start.lon_deg, s.start.alt_amsl_m,
                           s.local_port, s.remote_port] for s in group],
                "seed": args.seed + g, "truth": str(work / f"truth{g}.jsonl"),
                "arrivals": str(work / f"arrivals{g}.json"),
            }))  # fmt: skip
            sims.append(await asyncio.create_subprocess_exec(
                sys.executable, str(Path(__file__).resolve()), "--simulate", str(spec_path),
                stdout=asyncio.subprocess.DEVNULL,
            ))  # fmt: skip
        await asyncio.sleep(1.0)
        # The listening peer is a process of its own, so that its receive times are not
        # delayed by this process's simulator.
        sub_path = work / "received.jsonl"
        sub = await asyncio.create_subprocess_exec(
            sys.executable, str(Path(__file__).resolve()), "--subscribe", str(broker.port),
            str(sub_path), stdout=asyncio.subprocess.DEVNULL,
        )  # fmt: skip
        # This checkout first; whatever else PYTHONPATH holds stays reachable (as in the tests).
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            filter(None, [str(REPO), os.environ.get("PYTHONPATH")])
        ))  # fmt: skip
        for k, d in enumerate(drones):
            argv = [
                sys.executable, "-m", "flight.cli", "run", "-q",
                "--drone-id", str(d.drone_id),
                "--dest=" + ",".join(f"{c:.4f}" for c in d.destination),
                "--connect", f"udpin://127.0.0.1:{specs[k].remote_port}",
                "--broker", f"mqtt://127.0.0.1:{broker.port}",
                "--camera", f"{pose.lat_deg},{pose.lon_deg},{pose.alt_amsl_m},{pose.heading_deg}",
                "--takeoff-alt", f"{float(camera.height_above_ground(np.array(d.start))):.3f}",
                "--log", str(work / f"drone{d.drone_id}.jsonl"),
                "--connect-timeout", "120", "--broker-timeout", "60",
            ]  # fmt: skip
            out = (work / f"drone{d.drone_id}.out").open("wb")
            procs.append(
                await asyncio.create_subprocess_exec(
                    *argv, stdout=out, stderr=asyncio.subprocess.STDOUT, env=env, cwd=str(REPO)
                )
            )
            if args.stagger:
                # One start-up at a time: a Python start-up takes a second of CPU, and N of
                # them at once would starve the drones already flying (a real swarm does not
                # boot on one machine). Next one once this one's control loop runs.
                log = work / f"drone{d.drone_id}.jsonl"
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and procs[-1].returncode is None:
                    if log.exists() and log.stat().st_size > 0:
                        break
                    await asyncio.sleep(0.1)
            out.close()

        def phases() -> list[str | None]:
            out: list[str | None] = []
            for d in drones:
                out.append(last_phase(work / f"drone{d.drone_id}.jsonl"))
            return out

        t_start = time.monotonic()
        while not all(p in ("fly", "hold") for p in phases()):
            if time.monotonic() - t_start > args.timeout or any(
                p.returncode is not None for p in procs
            ):
                break  # measure what there is; the exit codes say who gave up
            await asyncio.sleep(0.2)
        w0 = time.time()
        cpu0 = [cpu_seconds(p.pid) for p in procs]
        while not all(p == "hold" for p in phases()):
            if time.monotonic() - t_start > args.timeout or any(
                p.returncode is not None for p in procs
            ):
                break  # a runner gave up (its failsafe took over...): measure what there is
            await asyncio.sleep(0.2)
        await asyncio.sleep(args.hold_window)
        w1 = time.time()
        cpu1 = [cpu_seconds(p.pid) for p in procs]
        # The steady state: every drone holding, nothing starting or arriving; a fixed length,
        # so that the figure does not depend on how long the flights took.
        all_hold = all(p == "hold" for p in phases())
        if args.steady_window > 0 and all_hold and all(p.returncode is None for p in procs):
            await asyncio.sleep(args.steady_window)
        w2 = time.time()
        cpu2 = [cpu_seconds(p.pid) for p in procs]
        steady_ok = (
            all_hold
            and all(p == "hold" for p in phases())
            and all(p.returncode is None for p in procs)
        )
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
        codes = [await asyncio.wait_for(p.wait(), 60) for p in procs]
        sub.send_signal(signal.SIGTERM)
        await sub.wait()
        for sim in sims:
            sim.send_signal(signal.SIGTERM)
        for sim in sims:
            await sim.wait()
        for line in sub_path.read_text().splitlines():
            with contextlib.suppress(ValueError):
                drone, seq, at = json.loads(line)
                received[(drone, seq)] = at
    finally:
        for p in [*procs, *sims, *([sub] if sub is not None else [])]:
            if p.returncode is None:
                p.kill()
                await p.wait()
        broker.close()

    arrivals, late_ticks, sim_ticks, truth = load_truth(work, len(groups), frame)
    rates, gaps = [], []
    for a in arrivals:
        ts = np.array([t for t in a if w0 <= t <= w1])
        if ts.size > 1:
            rates.append((ts.size - 1) / (ts[-1] - ts[0]))
            gaps.extend(np.diff(ts).tolist())
    ctl_rates, ctl_gaps, latencies = [], [], []
    for d in drones:
        lines = (work / f"drone{d.drone_id}.jsonl").read_text().splitlines()
        ticks = [json.loads(x) for x in lines if '"phase"' in x]
        window = [t for t in ticks if w0 <= t["t"] <= w1]
        tt = np.array([t["mono"] for t in window])
        if tt.size > 1:
            ctl_rates.append((tt.size - 1) / (tt[-1] - tt[0]))
            ctl_gaps.extend(np.diff(tt).tolist())
        for t in window:
            own, pub = t.get("own"), t.get("pub_t")
            if own and pub is not None and (d.drone_id, own["seq"]) in received:
                latencies.append(received[(d.drone_id, own["seq"])] - pub)
    hovers, waits, stale_seen = [], [], 0
    for d in drones:
        lines = (work / f"drone{d.drone_id}.jsonl").read_text().splitlines()
        summary = next((json.loads(x) for x in reversed(lines) if '"summary"' in x), None)
        if summary is not None:
            hovers.append(float(summary.get("hover_s", 0.0)))
            waits.append(float(summary.get("wait_ticks", 0)) / 20.0)
        ticks = [json.loads(x) for x in lines if '"phase"' in x]
        stale_seen = max([stale_seen] + [
            max((p["age"] for p in t["peers"] if p["age"] is not None), default=0.0)
            for t in ticks
        ])  # fmt: skip
    cpu = [100 * (b - a) / (w1 - w0) for a, b in zip(cpu0, cpu1, strict=True)]
    steady = (
        [100 * (b - a) / (w2 - w1) for a, b in zip(cpu1, cpu2, strict=True)]
        if steady_ok and args.steady_window > 0
        else []
    )
    flying = [(p, m) for (t, p, m) in truth if w0 <= t <= w1]
    overlap_window = sum(bool(np.triu(overlap_matrix(p, camera, 0.12, 0.0), 1).any())
                         for p, _ in flying if (p[:, 1] > 0).all())  # fmt: skip
    whole = whole_flight_overlap(truth, camera, drones)
    final = truth[-1][1] if truth else np.zeros((n, 3))
    arrived = [bool(np.linalg.norm(final[k] - np.array(d.destination)) < 0.5)
               for k, d in enumerate(drones)]  # fmt: skip
    result = {
        "drones": n,
        "work_dir": str(work),
        "cores": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": round(os.getloadavg()[0], 2),
        "event_loop": event_loop_name(),
        "window_s": round(w1 - w0, 2),
        "setpoint_rate_hz": round(pct(rates, 50), 2),
        "setpoint_rate_min_hz": round(min(rates), 2) if rates else math.nan,
        "setpoint_gap_p99_ms": round(1e3 * pct(gaps, 99), 1),
        "setpoint_gap_max_ms": round(1e3 * max(gaps), 1) if gaps else math.nan,
        "control_rate_hz": round(pct(ctl_rates, 50), 2),
        "control_gap_p99_ms": round(1e3 * pct(ctl_gaps, 99), 1),
        "state_latency_p50_ms": round(1e3 * pct(latencies, 50), 2),
        "state_latency_p99_ms": round(1e3 * pct(latencies, 99), 2),
        "state_samples": len(latencies),
        "runner_cpu_percent": round(pct(cpu, 50), 2),
        "runner_cpu_max_percent": round(max(cpu), 2),
        "steady_window_s": round(w2 - w1, 2) if steady else 0.0,
        "runner_cpu_steady_percent": round(pct(steady, 50), 2),
        "runner_cpu_steady_max_percent": round(max(steady), 2) if steady else math.nan,
        "simulator_processes": len(groups),
        "simulator_late_ticks": late_ticks,
        "simulator_ticks": sim_ticks,
        "overlap_frames": whole["frames"],
        "overlap_frames_in_window": int(overlap_window),
        "overlap_pairs": whole["pairs"],
        "behind_camera_frames": whole["behind_camera_frames"],
        "truth_span_s": whole["span_s"],
        "truth_samples": whole["samples"],
        "arrived": int(sum(arrived)),
        "exit_codes": codes,
        "hovered_drones": sum(h > 0 for h in hovers),
        "hover_s_total": round(sum(hovers), 2),
        "hover_s_max": round(max(hovers), 2) if hovers else 0.0,
        "planner_wait_s_total": round(sum(waits), 2),
        "peer_age_max_s": round(stale_seen, 2),
    }
    result["held_20hz"] = bool(
        result["setpoint_rate_hz"] >= 19.0 and result["setpoint_gap_p99_ms"] <= 75.0
        and result["control_rate_hz"] >= 19.0 and result["control_gap_p99_ms"] <= 75.0
    )  # fmt: skip
    result["targets_met"] = bool(
        result["held_20hz"] and result["state_latency_p99_ms"] <= 10.0
        and result["runner_cpu_percent"] <= 5.0
    )  # fmt: skip
    return result


def load_truth(
    work: Path, processes: int, frame: CameraFrame
) -> tuple[list[list[float]], int, int, list[tuple[float, np.ndarray, np.ndarray]]]:
    """The simulator processes' records: setpoint arrivals, late and all ticks, and the ground
    truth on one timeline: (wall time, positions (n, 3), judged (n,)) per sample."""
    arrivals: list[list[float]] = []
    late_ticks = sim_ticks = 0
    # per simulator process: walls (T,), positions (T, k, 3), judged (T, k): in the air and
    # not taking off (PX4's TAKEOFF climb is excused, as flight demo excuses it)
    series = []
    for g in range(processes):
        with contextlib.suppress(OSError):  # written at the end: a killed run has none
            out = json.loads((work / f"arrivals{g}.json").read_text())
            arrivals += out["arrivals"]
            late_ticks += out["late_ticks"]
            sim_ticks += out["ticks"]
        walls, positions, judged = [], [], []
        for line in (work / f"truth{g}.jsonl").read_text().splitlines():
            with contextlib.suppress(ValueError, KeyError):
                smp = json.loads(line)
                vs = sorted(smp["vehicles"], key=lambda v: v["sys_id"])
                row = [frame.from_geodetic(v["lat"], v["lon"], v["alt"]) for v in vs]
                flags = [v["landed_state"] == "IN_AIR" and v["mode"] != "TAKEOFF" for v in vs]
                walls.append(smp["wall"])
                positions.append(row)
                judged.append(flags)
        series.append((np.array(walls), np.array(positions), np.array(judged, dtype=bool)))
    # One timeline (the first process's samples); the others' nearest sample at each time.
    truth = []
    for i, t in enumerate(series[0][0]):
        rows, flags = [series[0][1][i]], [series[0][2][i]]
        for walls, positions, judged in series[1:]:
            j = int(np.argmin(np.abs(walls - t)))
            rows.append(positions[j])
            flags.append(judged[j])
        truth.append((float(t), np.vstack(rows), np.concatenate(flags)))
    return arrivals, late_ticks, sim_ticks, truth


def whole_flight_overlap(
    truth: list[tuple[float, np.ndarray, np.ndarray]], camera: Any, drones: list[Any]
) -> dict[str, Any]:
    """Overlap on the ground truth over the whole run, not only the measured window: at every
    sample, every pair of drones that are both in the air and not taking off (true radius, no
    margin). A drone in the air at or behind the camera plane is out of the image altogether:
    counted apart (``behind_camera_frames``), never silently skipped."""
    frames = behind = 0
    pairs: dict[tuple[int, int], list[float]] = {}
    t0 = truth[0][0] if truth else 0.0
    for t, p, judged in truth:
        in_view = judged & (p[:, 1] > 0)
        if (judged & (p[:, 1] <= 0)).any():
            behind += 1
        idx = np.nonzero(in_view)[0]
        if idx.size < 2:
            continue
        m = np.triu(overlap_matrix(p[idx], camera, 0.12, 0.0), 1)
        if not m.any():
            continue
        frames += 1
        for a, b in zip(*np.nonzero(m), strict=True):
            key = (drones[idx[a]].drone_id, drones[idx[b]].drone_id)
            pairs.setdefault(key, []).append(t - t0)
    return {
        "frames": frames,
        "behind_camera_frames": behind,
        "pairs": [{"drones": list(k), "frames": len(v), "first_s": round(v[0], 2),
                   "last_s": round(v[-1], 2)} for k, v in sorted(pairs.items())],  # fmt: skip
        "span_s": round(truth[-1][0] - t0, 2) if truth else 0.0,
        "samples": len(truth),
    }


async def simulate(spec_path: Path) -> None:
    """The vehicles, in a process of their own; notes when each setpoint reaches a vehicle."""
    spec = json.loads(spec_path.read_text())
    specs = [InstanceSpec(k, Geodetic(lat, lon, alt), local, remote)
             for k, lat, lon, alt, local, remote in spec["specs"]]  # fmt: skip
    swarm = SimSwarm(specs, ready_delay_s=1.0, seed=spec["seed"], truth_path=Path(spec["truth"]),
                     truth_hz=10.0)  # fmt: skip
    arrivals: list[list[float]] = [[] for _ in specs]
    for k, v in enumerate(swarm.vehicles):
        offer = v.model.offer_setpoint

        def recording(*a: Any, _offer: Any = offer, _k: int = k) -> bool:
            ok = bool(_offer(*a))
            if ok:
                arrivals[_k].append(time.time())
            return ok

        v.model.offer_setpoint = recording  # type: ignore[method-assign]
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await swarm.start()
    await stop.wait()
    await swarm.stop()
    Path(spec["arrivals"]).write_text(
        json.dumps({"arrivals": arrivals, "late_ticks": swarm.late_ticks, "ticks": swarm.ticks})
    )


async def subscriber(port: int, path: Path) -> None:
    """One more peer on the broker: notes when each drone's state arrives."""
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    with path.open("w") as out:
        async with aiomqtt.Client("127.0.0.1", port) as client:
            await client.subscribe("vlc/default/drones/+/state", qos=0)

            async def take() -> None:
                async for m in client.messages:
                    now = time.time()
                    if isinstance(m.payload, bytes) and m.payload and not m.retain:
                        with contextlib.suppress(ValueError, KeyError):
                            d = json.loads(m.payload)
                            out.write(json.dumps([int(d["id"]), int(d["seq"]), now]) + "\n")

            task = asyncio.create_task(take())
            await stop.wait()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


def judge(args: argparse.Namespace) -> dict[str, Any]:
    """The whole-run overlap of an earlier run, from the records it left in its work directory."""
    scenario = scenario_for(args.drones)
    drones = random_drones(scenario, args.drones, np.random.default_rng(args.seed))
    processes = len(list(args.judge.glob("truth*.jsonl")))
    _, _, _, truth = load_truth(args.judge, processes, CameraFrame(DEFAULT_GEODETIC))
    return {"drones": args.drones, "work_dir": str(args.judge),
            **whole_flight_overlap(truth, scenario.camera, drones)}  # fmt: skip


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "--simulate":
        asyncio.run(simulate(Path(sys.argv[2])))
        return 0
    if len(sys.argv) == 4 and sys.argv[1] == "--subscribe":
        asyncio.run(subscriber(int(sys.argv[2]), Path(sys.argv[3])))
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--drones", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--hold-window", type=float, default=3.0, help="seconds measured after all hold (default 3)"
    )
    p.add_argument(
        "--steady-window", type=float, default=10.0,
        help="then seconds of every drone holding, for runner_cpu_steady_percent (10; 0: none)",
    )  # fmt: skip
    p.add_argument("--timeout", type=float, default=600.0)
    p.add_argument("--per-sim", type=int, default=4, help="vehicles per simulator process (4)")
    p.add_argument(
        "--no-stagger",
        dest="stagger",
        action="store_false",
        help="start all runners at once (default: one after another)",
    )
    p.add_argument("--json", type=Path, dest="json_path")
    p.add_argument(
        "--judge", type=Path, metavar="DIR",
        help="judge the overlap of an earlier run's records in DIR (its work directory, "
        "printed at the start; same --drones and --seed) instead of flying",
    )  # fmt: skip
    args = p.parse_args()
    result = judge(args) if args.judge else asyncio.run(run(args))
    for k, v in result.items():
        print(f"{k:24s} {v}")
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2) + "\n")
        print(f"written to {args.json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
