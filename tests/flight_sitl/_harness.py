"""Fly ``flight run`` subprocesses against headless vehicles and judge them by ground truth.

A :class:`Field` is one test's world: the camera's geodetic pose, a real Mosquitto broker (the
``mosquitto`` fixture), vehicles spawned on the ground below each drone's camera-frame start,
and a recorder that samples every vehicle's position at 20 Hz. With the built-in simulator
(``sitl.SimSwarm``, in the test's event loop) the samples are the simulator's ground truth;
against real PX4 SITL they are PX4's own position estimate, read from its ground-station link
(SIH's estimate stays within centimetres of its truth).

The runners are real processes (``python -m flight.cli run``) speaking real MAVLink to the
vehicles through MAVSDK and real MQTT to the broker.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from flight._state import Vec3
from flight.camera import Camera
from flight.frames import CameraFrame
from flight.overlap import overlap_matrix, separation_matrix
from flight.scenario import GeodeticPose
from sitl import Geodetic, InstanceSpec, SimSwarm
from sitl.gnss import GnssErrorModel
from tests.mqtt_broker import MosquittoBroker
from tests.sitl._helpers import free_udp_ports

# PX4's default SITL home; the camera's optical centre stands 1 m above that ground.
GROUND_ALT_M = 488.0
POSE = GeodeticPose(47.397742, 8.545594, GROUND_ALT_M + 1.0, heading_deg=30.0)
CAMERA = Camera.simulation()
DRONE_RADIUS_M = 0.12
REPO = Path(__file__).resolve().parents[2]


@dataclass
class Sample:
    mono: float
    positions: np.ndarray  # (N, 3) camera frame
    modes: list[str]
    in_air: list[bool]
    armed: list[bool]


@dataclass
class Runner:
    drone_id: int
    process: asyncio.subprocess.Process
    log: Path
    out: Path
    started: float

    def records(self) -> list[dict[str, Any]]:
        lines = self.log.read_text().splitlines() if self.log.exists() else []
        return [json.loads(line) for line in lines if line.strip()]

    def ticks(self) -> list[dict[str, Any]]:
        return [r for r in self.records() if "phase" in r]

    def summary(self) -> dict[str, Any]:
        final = [r for r in self.records() if r.get("kind") == "summary"]
        assert final, f"drone {self.drone_id} wrote no summary; its output:\n{self.output()}"
        return final[-1]

    def output(self) -> str:
        return self.out.read_text(errors="replace") if self.out.exists() else ""

    async def wait(self, timeout_s: float) -> int:
        try:
            return await asyncio.wait_for(self.process.wait(), timeout_s)
        except TimeoutError:
            self.process.kill()
            await self.process.wait()
            raise AssertionError(
                f"drone {self.drone_id}'s runner did not finish within {timeout_s:g} s; its "
                f"output:\n{self.output()}"
            ) from None

    def signal(self, sig: signal.Signals) -> None:
        if self.process.returncode is None:
            self.process.send_signal(sig)


@dataclass
class Field:
    """One test's world; ``starts`` are camera-frame positions the drones take off into."""

    broker: MosquittoBroker
    workdir: Path
    starts: Sequence[Vec3]
    pose: GeodeticPose = POSE
    backend: str = "builtin"
    """``builtin``: the simulator in this event loop; ``px4``: PX4 SITL from $PX4_DIR."""
    sim_params: dict[str, float] | None = None
    gnss_bias_m: float = 0.0
    """The stand-in's reported positions biased like a GNSS receiver of this sigma
    (sitl.gnss, as ``python -m sitl sim --gnss-bias``); the truth stays true."""
    swarm: SimSwarm | None = None
    _gcs: Any = None
    specs: list[InstanceSpec] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    runners: dict[int, Runner] = field(default_factory=dict)
    _recorder: asyncio.Task[None] | None = None

    @property
    def frame(self) -> CameraFrame:
        return CameraFrame(self.pose)

    def spawn_points(self) -> list[Geodetic]:
        return [Geodetic(*self.frame.ground_below(s, GROUND_ALT_M)) for s in self.starts]

    def takeoff_alt(self, k: int) -> float:
        return float(CAMERA.height_above_ground(np.array(self.starts[k]))) + 0.0

    async def __aenter__(self) -> Field:
        if self.backend == "px4":
            return await self._enter_px4()
        ports = free_udp_ports(2 * len(self.starts))
        self.specs = [
            InstanceSpec(k, spawn, ports[2 * k], ports[2 * k + 1])
            for k, spawn in enumerate(self.spawn_points())
        ]
        gnss = (
            GnssErrorModel.from_bias(self.gnss_bias_m, smoothing_s=1.0)
            if self.gnss_bias_m > 0 else None
        )  # fmt: skip
        self.swarm = SimSwarm(self.specs, ready_delay_s=1.0, params=self.sim_params, seed=7,
                              gnss=gnss)  # fmt: skip
        await self.swarm.start()
        self._recorder = asyncio.create_task(self._record())
        return self

    async def _enter_px4(self) -> Field:
        from flight._demo import _GcsRecorder
        from sitl import launch, px4_local_port, px4_remote_port

        n = len(self.starts)
        spawns = self.spawn_points()
        self.specs = [
            InstanceSpec(k, spawns[k], px4_local_port(k), px4_remote_port(k)) for k in range(n)
        ]
        self._gcs = _GcsRecorder(self.workdir / "px4_gcs.jsonl", n)
        self._gcs.start()
        await asyncio.to_thread(
            launch.up_px4, n, starts=spawns, run_dir=self.workdir / "px4", params=self.sim_params
        )
        self._recorder = asyncio.create_task(self._record_px4())
        return self

    async def _record_px4(self) -> None:
        frame = self.frame
        assert self._gcs is not None
        last: dict[str, Any] | None = None
        while True:
            await asyncio.sleep(0.05)
            sample = self._gcs.latest()
            if sample is None or sample is last:
                continue  # nothing new: a repeated sample would look like a vehicle at rest
            last = sample
            vs = sorted(sample["vehicles"], key=lambda v: v["sys_id"])
            self.samples.append(
                Sample(
                    time.monotonic(),
                    np.array([frame.from_geodetic(v["lat"], v["lon"], v["alt"]) for v in vs]),
                    [v["mode"] for v in vs],
                    [v["landed_state"] != "ON_GROUND" for v in vs],
                    [v["armed"] for v in vs],
                )
            )

    def ready(self) -> bool:
        """Every vehicle is ready to arm."""
        if self.swarm is not None:
            return self.swarm.all_ready
        return bool(self.samples)

    async def __aexit__(self, *exc: object) -> None:
        for r in self.runners.values():
            if r.process.returncode is None:
                r.process.kill()
                await r.process.wait()
        if self._recorder is not None:
            self._recorder.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._recorder
        if self.swarm is not None:
            await self.swarm.stop()
        if self.backend == "px4":
            from sitl import launch

            await asyncio.to_thread(launch.down, self.workdir / "px4")
            if self._gcs is not None:
                self._gcs.stop()
        if len(self.starts) > 1 and self.flying_samples():
            print(
                f"\n{self.workdir.name}: smallest image clearance while flying "
                f"{self.min_clearance_px():.1f} px over {len(self.flying_samples())} samples"
            )
        with (self.workdir / "truth.jsonl").open("w") as out:  # for a person looking into a failure
            for s in self.samples:
                out.write(json.dumps({"mono": s.mono, "pos": s.positions.round(3).tolist(),
                                      "modes": s.modes, "in_air": s.in_air}) + "\n")  # fmt: skip

    async def _record(self) -> None:
        assert self.swarm is not None
        frame = self.frame
        while True:
            truth = self.swarm.truth()
            self.samples.append(
                Sample(
                    time.monotonic(),
                    np.array([frame.from_geodetic(v.lat_deg, v.lon_deg, v.alt_amsl_m)
                              for v in truth.vehicles]),
                    [v.mode for v in truth.vehicles],
                    [v.landed_state != "ON_GROUND" for v in truth.vehicles],
                    [v.armed for v in truth.vehicles],
                )
            )  # fmt: skip
            await asyncio.sleep(0.05)

    def url(self, drone_id: int) -> str:
        return f"udpin://127.0.0.1:{self.specs[drone_id - 1].remote_port}"

    def camera_arg(self) -> str:
        p = self.pose
        return f"{p.lat_deg},{p.lon_deg},{p.alt_amsl_m},{p.heading_deg},{p.pitch_deg}"

    async def share_camera_pose(self) -> None:
        """Publish the camera's pose on the broker, retained, with the documented command
        (``flight camera-pose``), as an operator or the edge side does once per set-up."""
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "flight.cli", "camera-pose", "--broker", self.broker.url,
            "--camera", self.camera_arg(), env=env, cwd=str(REPO),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )  # fmt: skip
        out, _ = await proc.communicate()
        assert proc.returncode == 0, out.decode(errors="replace")

    async def start_runner(
        self, drone_id: int, dest: Vec3 | str, *extra: str, connect: str | None = None,
        takeoff: bool = True, camera: bool = True,
    ) -> Runner:  # fmt: skip
        """``camera=False``: no --camera (the runner takes the pose shared on the broker)."""
        log = self.workdir / f"drone{drone_id}.jsonl"
        out = self.workdir / f"drone{drone_id}.out"
        dest_text = dest if isinstance(dest, str) else ",".join(f"{c:g}" for c in dest)
        argv = [
            sys.executable, "-m", "flight.cli", "run",
            "--drone-id", str(drone_id),
            f"--dest={dest_text}",  # "=": a negative x must not read as an option
            "--connect", connect or self.url(drone_id),
            "--broker", self.broker.url,
            "--log", str(log),
            "--connect-timeout", "15",
        ]  # fmt: skip
        if camera:
            argv += ["--camera", self.camera_arg()]
        if takeoff and drone_id <= len(self.starts):
            argv += ["--takeoff-alt", f"{self.takeoff_alt(drone_id - 1):.3f}"]
        if self.backend == "px4" and self.gnss_bias_m > 0:
            # PX4 SIH's GNSS has white noise only: the runner adds the receiver's bias to what
            # PX4 reports, PX4's estimate (this Field's truth) stays true.
            argv += ["--inject-gnss-error", f"{self.gnss_bias_m:g}"]
        argv += list(extra)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
        with out.open("wb") as handle:
            proc = await asyncio.create_subprocess_exec(
                *argv, stdin=asyncio.subprocess.DEVNULL, stdout=handle,
                stderr=asyncio.subprocess.STDOUT, env=env, cwd=str(REPO),
            )  # fmt: skip
        runner = Runner(drone_id, proc, log, out, time.monotonic())
        self.runners[drone_id] = runner
        return runner

    async def wait_until(self, predicate: Any, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                outputs = "\n".join(f"--- drone {r.drone_id}:\n{r.output()[-3000:]}"
                                    for r in self.runners.values())  # fmt: skip
                raise AssertionError(f"{what} did not happen within {timeout_s:g} s\n{outputs}")
            await asyncio.sleep(0.05)

    async def mode_reported(self, drone_id: int, mode: str, timeout_s: float) -> str:
        """The vehicle's mode once it reports ``mode``, or its last mode after ``timeout_s``
        (PX4 reports its mode once a second, so a change is seen up to a second late)."""
        deadline = time.monotonic() + timeout_s
        while True:
            last = self.samples[-1].modes[drone_id - 1] if self.samples else "UNKNOWN"
            if last == mode or time.monotonic() > deadline:
                return last
            await asyncio.sleep(0.05)

    def phase_reached(self, drone_id: int, phase: str) -> bool:
        """Drone ``drone_id``'s runner has logged a tick in ``phase`` (e.g. "fly")."""
        runner = self.runners.get(drone_id)
        return runner is not None and any(t["phase"] == phase for t in runner.ticks()[-20:])

    # -- judging -----------------------------------------------------------------------------

    def flying_samples(
        self, ids: Sequence[int] | None = None, until: float = math.inf
    ) -> list[Sample]:
        """Samples at which every vehicle of ``ids`` is in the air and done taking off, up to
        the monotonic time ``until``."""
        idx = [i - 1 for i in (ids or range(1, len(self.starts) + 1))]
        return [
            s for s in self.samples
            if s.mono <= until and all(s.in_air[i] and s.modes[i] != "TAKEOFF" for i in idx)
        ]  # fmt: skip

    def overlap_frames(
        self, ids: Sequence[int] | None = None, until: float = math.inf
    ) -> list[tuple[float, int, int]]:
        """(time, drone a, drone b) of every sample (up to ``until``) at which two drones'
        images overlap, judged from the vehicles' positions with the true drone radius and no
        margin."""
        idx = [i - 1 for i in (ids or range(1, len(self.starts) + 1))]
        found = []
        for s in self.flying_samples(ids, until):
            pos = s.positions[idx]
            if (pos[:, 1] <= 0).any():
                continue
            ov = np.triu(overlap_matrix(pos, CAMERA, DRONE_RADIUS_M, 0.0), 1)
            for a, b in zip(*np.nonzero(ov), strict=True):
                found.append((s.mono, idx[int(a)] + 1, idx[int(b)] + 1))
        return found

    def min_clearance_px(
        self, ids: Sequence[int] | None = None, until: float = math.inf
    ) -> float:
        """The smallest gap between two drones' image disks while flying (up to ``until``), in
        pixels."""
        idx = [i - 1 for i in (ids or range(1, len(self.starts) + 1))]
        best = math.inf
        for s in self.flying_samples(ids, until):
            pos = s.positions[idx]
            if (pos[:, 1] <= 0).any():
                continue
            gap = separation_matrix(pos, CAMERA, DRONE_RADIUS_M, 0.0)
            best = min(best, float(gap.min()) * CAMERA.intrinsics.fx_px)
        return best

    def position(self, drone_id: int) -> np.ndarray:
        return np.asarray(self.samples[-1].positions[drone_id - 1])

    def ever_armed(self, drone_id: int) -> bool:
        return any(s.armed[drone_id - 1] for s in self.samples)


def modes_flown(runner: Runner) -> set[str]:
    return {t["mode"] for t in runner.ticks() if t["phase"] == "fly"}


def distance(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    return float(np.linalg.norm(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)))


class MavlinkTap(asyncio.DatagramProtocol):
    """A UDP relay between a runner and its vehicle that parses what the runner sends with
    pymavlink and notes the arrival time of every offboard setpoint.

    One socket on ``vehicle_port`` (where the vehicle sends): datagrams from the runner's port
    go on to the vehicle, everything else goes to the runner.
    """

    def __init__(self, vehicle_addr: tuple[str, int], runner_port: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.vehicle_addr = vehicle_addr
        self.runner_addr = ("127.0.0.1", runner_port)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.setpoints: list[tuple[float, Any]] = []
        self.transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def open(cls, vehicle_port: int, vehicle_addr: tuple[str, int]) -> MavlinkTap:
        (runner_port,) = free_udp_ports(1)
        loop = asyncio.get_running_loop()
        _, tap = await loop.create_datagram_endpoint(
            lambda: cls(vehicle_addr, runner_port), local_addr=("127.0.0.1", vehicle_port)
        )
        return tap

    @property
    def runner_url(self) -> str:
        return f"udpin://127.0.0.1:{self.runner_addr[1]}"

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        assert self.transport is not None
        if addr == self.runner_addr:
            now = time.monotonic()
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append((now, msg))
            self.transport.sendto(data, self.vehicle_addr)
        else:
            self.transport.sendto(data, self.runner_addr)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class CameraFeed:
    """The edge server on the stand-in's truth: every ``period_s`` a frame in which each drone
    the camera can detect (``Camera.detectable_mask``, the simulator's camera model) is
    measured at its true image centre plus ``sigma_px`` of Gaussian noise per axis, a frame
    missed now and then (``miss_rate``), published on ``<prefix>/drones/<id>/measurement``
    ``latency_s`` after the frame, stamped with the frame's time, as ``edge serve`` does."""

    def __init__(
        self, field: Field, *, period_s: float = 0.05, sigma_px: float = 1.0,
        latency_s: float = 0.1, miss_rate: float = 0.05, seed: int = 11,
    ) -> None:  # fmt: skip
        self.field = field
        self.period_s, self.sigma_px = period_s, sigma_px
        self.latency_s, self.miss_rate = latency_s, miss_rate
        self.rng = np.random.default_rng(seed)
        self.published = 0
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> CameraFeed:
        self._task = asyncio.create_task(self._run())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            # aiomqtt's exit waits without a bound for paho's "disconnected" after sending
            # DISCONNECT; once (1 suite run in many) that never came and the whole suite hung
            # here after both runners had ended. A second cancel after the bound ends it.
            with contextlib.suppress(asyncio.CancelledError, TimeoutError):
                await asyncio.wait_for(self._task, 5.0)

    async def _run(self) -> None:
        import aiomqtt

        from flight._state import CameraMeasurement
        from flight._wire import encode_measurement, measurement_topic

        swarm = self.field.swarm
        assert swarm is not None, "the camera feed films the stand-in's truth"
        frame_no = 0
        pending: list[tuple[float, CameraMeasurement]] = []
        async with aiomqtt.Client(self.field.broker.host, self.field.broker.port) as client:
            while True:
                await asyncio.sleep(self.period_s)
                truth = swarm.truth()
                frame_no += 1
                pos = np.array([self.field.frame.from_geodetic(v.lat_deg, v.lon_deg,
                                                               v.alt_amsl_m)
                                for v in truth.vehicles])  # fmt: skip
                seen = CAMERA.detectable_mask(pos, DRONE_RADIUS_M)
                seen &= self.rng.random(len(pos)) >= self.miss_rate
                for k in np.nonzero(seen)[0].tolist():
                    centre, radius = CAMERA.project(pos[k], DRONE_RADIUS_M)
                    noise = self.rng.normal(0.0, self.sigma_px, 2)
                    size = float(2 * radius)
                    m = CameraMeasurement(
                        truth.vehicles[k].sys_id, "cam0", frame_no, truth.wall,
                        (float(centre[0] + noise[0]), float(centre[1] + noise[1])),
                        (size, size), self.sigma_px,
                    )  # fmt: skip
                    pending.append((time.monotonic() + self.latency_s, m))
                due = [m for at, m in pending if at <= time.monotonic()]
                pending = [(at, m) for at, m in pending if at > time.monotonic()]
                for m in due:
                    await client.publish(
                        measurement_topic("vlc/default", m.drone_id), encode_measurement(m), qos=0
                    )
                    self.published += 1
