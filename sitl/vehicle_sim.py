"""The built-in PX4-compatible vehicle simulator: many headless vehicles in one asyncio process.

Each instance k (0-based) behaves on the wire like PX4 SITL instance k: it binds UDP
``14580+k``, sends to ``14540+k`` (from k = 10 on, PX4 sends every instance to 14549, and so does
this), answers whoever last spoke to it, and is MAVLink system ``k+1``. Optionally it also talks
to a ground station on 14550 from port ``18570+k``, as PX4 does, so QGroundControl can watch.

Run it::

    python -m sitl sim --drones 3 --truth out/truth.jsonl

or in-process with :class:`SimSwarm`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from sitl._endpoint import MavlinkEndpoint
from sitl._model import Geodetic, NoiseSpec, VehicleModel
from sitl.conventions import (
    GCS_PORT,
    PX4_GCS_LOCAL_PORT_BASE,
    PX4_LOCAL_PORT_BASE,
    PX4_REMOTE_PORT_BASE,
    px4_local_port,
    px4_remote_port,
)
from sitl.gnss import GnssErrorModel

# PX4's default SITL home (Zurich), the origin of the default start line.
DEFAULT_ORIGIN = Geodetic(47.397742, 8.545594, 488.0)
DEFAULT_SPACING_M = 3.0


def default_starts(count: int, origin: Geodetic = DEFAULT_ORIGIN) -> list[Geodetic]:
    """A line of start positions ``DEFAULT_SPACING_M`` apart, eastward from ``origin``."""
    import pymap3d

    starts = []
    for k in range(count):
        lat, lon, alt = pymap3d.ned2geodetic(
            0.0, k * DEFAULT_SPACING_M, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_amsl_m
        )
        starts.append(Geodetic(float(lat), float(lon), float(alt)))
    return starts


def parse_start(text: str) -> Geodetic:
    """``"LAT,LON,ALT"`` (degrees, degrees, metres AMSL) into a start position."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"start {text!r} is not LAT,LON,ALT (degrees, degrees, metres AMSL)")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"start {text!r} is not three numbers LAT,LON,ALT") from None
    try:
        return Geodetic(lat, lon, alt)
    except ValueError as exc:
        raise ValueError(f"start {text!r}: {exc}") from None


@dataclass(frozen=True)
class InstanceSpec:
    """Where one simulated vehicle lives on the network and on the globe."""

    index: int
    start: Geodetic
    local_port: int
    remote_port: int
    gcs: bool = False
    host: str = "127.0.0.1"
    gcs_local_port: int | None = None
    """The port of the ground-station link (default 18570+k, as PX4)."""
    gcs_port: int = GCS_PORT
    """Where the ground-station link sends (QGroundControl listens on 14550)."""

    @property
    def sys_id(self) -> int:
        return self.index + 1

    @classmethod
    def px4(cls, k: int, start: Geodetic, *, gcs: bool = False) -> InstanceSpec:
        return cls(k, start, px4_local_port(k), px4_remote_port(k), gcs)


@dataclass(frozen=True)
class VehicleTruth:
    """One vehicle's ground truth at one moment."""

    sys_id: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    north_m: float
    east_m: float
    down_m: float
    v_north: float
    v_east: float
    v_down: float
    armed: bool
    mode: str
    landed_state: str

    def as_json(self) -> dict[str, Any]:
        return {
            "sys_id": self.sys_id,
            "lat": self.lat_deg,
            "lon": self.lon_deg,
            "alt": self.alt_amsl_m,
            "ned": [self.north_m, self.east_m, self.down_m],
            "vel_ned": [self.v_north, self.v_east, self.v_down],
            "armed": self.armed,
            "mode": self.mode,
            "landed_state": self.landed_state,
        }


@dataclass(frozen=True)
class TruthSample:
    t: float
    """Simulated seconds since the swarm started."""
    wall: float
    """``time.time()`` when sampled."""
    vehicles: tuple[VehicleTruth, ...]

    def as_json(self) -> dict[str, Any]:
        return {"t": self.t, "wall": self.wall, "vehicles": [v.as_json() for v in self.vehicles]}


@dataclass
class SimVehicle:
    """One simulated vehicle: its model and its MAVLink links."""

    spec: InstanceSpec
    model: VehicleModel
    links: list[MavlinkEndpoint] = field(default_factory=list)

    def truth(self) -> VehicleTruth:
        pos, vel = self.model.true_ned()
        geo = self.model.to_geodetic(pos)
        return VehicleTruth(
            self.spec.sys_id,
            geo.lat_deg,
            geo.lon_deg,
            geo.alt_amsl_m,
            pos.n,
            pos.e,
            pos.d,
            vel.n,
            vel.e,
            vel.d,
            self.model.armed,
            self.model.mode.value,
            self.model.landed_state.name,
        )

    def corrupt_velocity(self, corrupt: bool = True) -> None:
        """Fault injection: send a non-finite velocity estimate (LOCAL_POSITION_NED vx NaN)."""
        self.model.velocity_fault = corrupt

    def drop_setpoints(self, drop: bool = True) -> None:
        """Fault injection: lose every setpoint on the way in, as a broken link would."""
        self.model.setpoint_drop = drop

    def refuse_offboard(self, times: int = 1) -> None:
        """Fault injection: refuse the next ``times`` switches to Offboard with PX4's answer
        and text, though setpoints arrive (PX4 refuses so while its offboard check fails)."""
        self.model.offboard_refusals = _count("refusals", times)

    def ignore_offboard_switch(self, times: int = 1) -> None:
        """Fault injection: accept the next ``times`` switches to Offboard but stay in the
        mode the vehicle is in, as PX4 v1.16 SIH once did after its take-off (BENCHMARKS.md,
        "The PX4 suite, session 6": accepted, still HOLD 3 s later)."""
        self.model.offboard_switches_ignored = _count("ignored switches", times)


class SimSwarm:
    """Many simulated vehicles in one event loop, at real time times ``speed``."""

    def __init__(  # noqa: PLR0913 - keyword-only simulator settings, each with a default
        self,
        specs: Sequence[InstanceSpec],
        *,
        speed: float = 1.0,
        noise: NoiseSpec | None = None,
        seed: int = 0,
        ready_delay_s: float = 5.0,
        params: dict[str, float] | None = None,
        tick_hz: float = 50.0,
        truth_path: Path | None = None,
        truth_hz: float = 10.0,
        keep_truth: int = 0,
        gnss: GnssErrorModel | None = None,
    ) -> None:
        """``gnss``: every vehicle's reported position biased by this receiver model
        (sitl.gnss; each vehicle its own bias), its ground truth true. None: no bias."""
        if not specs:
            raise ValueError("a swarm needs at least one vehicle")
        if not (math.isfinite(speed) and 0.5 <= speed <= 50.0):
            raise ValueError(
                f"speed factor {speed!r} is not in [0.5, 50]"
                " (below 0.5, MAVSDK's 3 s heartbeat timeout drops the link)"
            )
        if not (math.isfinite(tick_hz) and 5.0 <= tick_hz <= 1000.0):
            raise ValueError(f"tick rate {tick_hz!r} Hz is not in [5, 1000]")
        if not (math.isfinite(truth_hz) and 0.1 <= truth_hz <= 200.0):
            raise ValueError(f"truth rate {truth_hz!r} Hz is not in [0.1, 200]")
        ids = [s.sys_id for s in specs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"instance indices must be unique, got {[s.index for s in specs]}")
        self.speed = speed
        self.tick_hz = tick_hz
        self.truth_hz = truth_hz
        self.truth_path = truth_path
        self.vehicles = [
            SimVehicle(
                spec,
                VehicleModel(
                    spec.sys_id,
                    spec.start,
                    params=params,
                    noise=noise,
                    seed=seed,
                    ready_delay_s=ready_delay_s,
                    gnss=gnss,
                ),
            )
            for spec in specs
        ]
        self.sim_time = 0.0
        self.ticks = 0
        self.late_ticks = 0
        self._keep_truth = keep_truth
        self._truth: list[TruthSample] = []
        self._truth_file: IO[str] | None = None
        self._next_truth = 0.0
        self._task: asyncio.Task[None] | None = None
        self._t0_wall = 0.0

    def vehicle(self, sys_id: int) -> SimVehicle:
        for v in self.vehicles:
            if v.spec.sys_id == sys_id:
                return v
        raise KeyError(f"no simulated vehicle with system id {sys_id}")

    async def start(self) -> None:
        """Bind every vehicle's ports and start the clock. Raises OSError if a port is taken."""
        loop = asyncio.get_running_loop()
        self._t0_wall = time.time()
        try:
            for v in self.vehicles:
                await self._open_link(
                    loop, v, (v.spec.host, v.spec.local_port), ("127.0.0.1", v.spec.remote_port)
                )
                if v.spec.gcs:
                    await self._open_link(
                        loop,
                        v,
                        (
                            v.spec.host,
                            v.spec.gcs_local_port or PX4_GCS_LOCAL_PORT_BASE + v.spec.index,
                        ),
                        ("127.0.0.1", v.spec.gcs_port),
                    )
        except OSError:
            self._close_links()
            raise
        if self.truth_path is not None:
            self.truth_path.parent.mkdir(parents=True, exist_ok=True)
            self._truth_file = self.truth_path.open("a", encoding="utf-8", buffering=1)
        self._task = asyncio.create_task(self._run(), name="sitl-swarm")

    async def _open_link(
        self,
        loop: asyncio.AbstractEventLoop,
        v: SimVehicle,
        local: tuple[str, int],
        remote: tuple[str, int],
    ) -> None:
        def make() -> MavlinkEndpoint:
            return MavlinkEndpoint(
                v.model, remote, time_us=self._time_us, name=f"vehicle {v.spec.sys_id}"
            )

        try:
            _, endpoint = await loop.create_datagram_endpoint(make, local_addr=local)
        except OSError as exc:
            raise OSError(
                exc.errno,
                f"vehicle {v.spec.sys_id}: cannot bind UDP {local[0]}:{local[1]} ({exc.strerror});"
                " is another simulator or PX4 instance running?",
            ) from exc
        v.links.append(endpoint)
        v.model.on_status_text = self._fan_out_status(v)

    @staticmethod
    def _fan_out_status(v: SimVehicle) -> Any:
        def say(severity: int, text: str) -> None:
            for link in v.links:
                link.status_text(severity, text)

        return say

    def _time_us(self) -> int:
        return int((self._t0_wall + self.sim_time) * 1e6)

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.tick_hz
        last = loop.time()
        next_tick = last + period
        while True:
            # Always yield, even when a tick overran: the vehicles' sockets are read by
            # other tasks of this loop, and a loop that never awaits stops reading them.
            await asyncio.sleep(max(next_tick - loop.time(), 0.0))
            now = loop.time()
            if now - next_tick > period:
                self.late_ticks += 1
                next_tick = now  # do not try to catch up a stall: time just runs on
            next_tick += period
            dt = min(now - last, 0.25) * self.speed
            last = now
            self.step(dt)

    def step(self, dt: float) -> None:
        """Advance all vehicles by ``dt`` simulated seconds and send what is due."""
        self.sim_time += dt
        self.ticks += 1
        for v in self.vehicles:
            v.model.step(dt)
            for link in v.links:
                link.tick(v.model.time)
        if self.sim_time + 1e-9 >= self._next_truth:  # float steps must not skip a tick
            self._next_truth = max(self._next_truth + 1.0 / self.truth_hz, self.sim_time)
            self._record_truth()

    def _record_truth(self) -> None:
        if self._truth_file is None and self._keep_truth <= 0:
            return
        sample = self.truth()
        if self._keep_truth > 0:
            self._truth.append(sample)
            if len(self._truth) > self._keep_truth:
                del self._truth[: len(self._truth) - self._keep_truth]
        if self._truth_file is not None:
            self._truth_file.write(json.dumps(sample.as_json(), separators=(",", ":")) + "\n")

    def truth(self) -> TruthSample:
        """Ground truth of every vehicle now."""
        return TruthSample(self.sim_time, time.time(), tuple(v.truth() for v in self.vehicles))

    def truth_history(self) -> list[TruthSample]:
        """The last ``keep_truth`` samples taken at ``truth_hz``."""
        return list(self._truth)

    @property
    def all_ready(self) -> bool:
        return all(v.model.ready for v in self.vehicles)

    def _close_links(self) -> None:
        for v in self.vehicles:
            for link in v.links:
                link.close()
            v.links.clear()

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._close_links()
        if self._truth_file is not None:
            self._truth_file.close()
            self._truth_file = None

    async def __aenter__(self) -> SimSwarm:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()


def build_specs(
    count: int,
    starts: Sequence[Geodetic] | None = None,
    *,
    gcs: bool = False,
    local_port_base: int = PX4_LOCAL_PORT_BASE,
    remote_port_base: int = PX4_REMOTE_PORT_BASE,
    host: str = "127.0.0.1",
    first_instance: int = 0,
) -> list[InstanceSpec]:
    """PX4's endpoints for ``count`` instances (optionally shifted, so tests can run side by
    side with a real swarm: instance k binds ``local_port_base+k`` and sends to
    ``remote_port_base+k``, or to ``remote_port_base+9`` from k = 10 on)."""
    if not 1 <= count <= 250:
        raise ValueError(f"drone count {count} is not in [1, 250]")
    if starts is None:
        starts = default_starts(count)
    if len(starts) != count:
        raise ValueError(f"{len(starts)} start positions given for {count} drones")
    if not 0 <= first_instance <= 250 - count:
        raise ValueError(f"first instance {first_instance} leaves no room for {count} drones")
    specs = []
    for i in range(count):
        k = first_instance + i
        remote = remote_port_base + k if k < 10 else remote_port_base + 9
        specs.append(InstanceSpec(k, starts[i], local_port_base + k, remote, gcs, host))
    return specs


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl sim",
        description="Headless PX4-compatible vehicles on PX4 SITL's UDP ports.",
    )
    p.add_argument("--drones", type=int, default=1, help="number of vehicles (default 1)")
    p.add_argument(
        "--first-instance",
        type=int,
        default=0,
        help="PX4 instance index of the first vehicle (default 0)",
    )
    p.add_argument(
        "--starts",
        nargs="*",
        default=None,
        metavar="LAT,LON,ALT",
        help="start position of each vehicle (ground, metres AMSL)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="simulation speed factor, like PX4_SIM_SPEED_FACTOR (default 1)",
    )
    p.add_argument("--no-noise", action="store_true", help="exact vehicles: no wander, no noise")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument(
        "--gnss-bias",
        type=float,
        default=0.0,
        metavar="SIGMA_M",
        help="bias every vehicle's reported position like a GNSS receiver of this 1-sigma per "
        "horizontal axis (vertical: half; wandering over 60 s, followed by the estimator with a "
        "1 s lag; sitl.gnss); the ground truth stays true (default 0: no bias)",
    )
    p.add_argument(
        "--ready-delay",
        type=float,
        default=5.0,
        help="simulated seconds from boot to ready-to-arm (default 5, like PX4)",
    )
    p.add_argument("--gcs", action="store_true", help="also talk to a ground station on 14550")
    p.add_argument("--local-port-base", type=int, default=PX4_LOCAL_PORT_BASE)
    p.add_argument("--remote-port-base", type=int, default=PX4_REMOTE_PORT_BASE)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--truth", type=Path, default=None, help="write ground truth JSON lines here")
    p.add_argument("--truth-hz", type=float, default=10.0, help="ground truth rate (default 10)")
    p.add_argument(
        "--stats",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="print CPU use, late ticks and message counts this often (0: never)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="stop after this many wall-clock seconds (0: run until SIGTERM/SIGINT)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a PX4 parameter on every vehicle, e.g. COM_OF_LOSS_T=2",
    )
    return p


def _gnss_model(sigma_m: float) -> GnssErrorModel | None:
    if not (math.isfinite(sigma_m) and 0.0 <= sigma_m <= 100.0):
        raise ValueError(f"--gnss-bias {sigma_m!r} is not a number of metres in [0, 100]")
    return GnssErrorModel.from_bias(sigma_m, smoothing_s=1.0) if sigma_m > 0 else None


def _parse_params(items: Sequence[str]) -> dict[str, float]:
    from sitl._params import Params

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--param {item!r} is not NAME=VALUE")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"--param {item!r}: {value!r} is not a number") from None
    Params(out)  # validates names and ranges
    return out


async def _serve(args: argparse.Namespace) -> int:
    starts = [parse_start(s) for s in args.starts] if args.starts else None
    specs = build_specs(
        args.drones,
        starts,
        gcs=args.gcs,
        local_port_base=args.local_port_base,
        remote_port_base=args.remote_port_base,
        host=args.host,
        first_instance=args.first_instance,
    )
    swarm = SimSwarm(
        specs,
        speed=args.speed,
        noise=NoiseSpec.off() if args.no_noise else None,
        seed=args.seed,
        ready_delay_s=args.ready_delay,
        params=_parse_params(args.param),
        truth_path=args.truth,
        truth_hz=args.truth_hz,
        gnss=_gnss_model(args.gnss_bias),
    )
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await swarm.start()
    for s in specs:
        print(
            f"vehicle {s.sys_id}: binds {s.host}:{s.local_port}, sends to 127.0.0.1:"
            f"{s.remote_port}; lat {s.start.lat_deg:.7f} lon {s.start.lon_deg:.7f}"
            f" alt {s.start.alt_amsl_m:.1f} m",
            flush=True,
        )
    stats = asyncio.create_task(_print_stats(swarm, args.stats)) if args.stats > 0 else None
    if args.duration > 0:
        loop.call_later(args.duration, stop.set)
    await stop.wait()
    if stats is not None:
        stats.cancel()
    await swarm.stop()
    print("simulator stopped", flush=True)
    return 0


async def _print_stats(swarm: SimSwarm, every: float) -> None:
    """Print how hard the simulator works: its own CPU time, late ticks, MAVLink traffic."""
    last_cpu, last_wall = time.process_time(), time.monotonic()
    last_sent = last_recv = 0
    while True:
        await asyncio.sleep(every)
        cpu, wall = time.process_time(), time.monotonic()
        links = [link for v in swarm.vehicles for link in v.links]
        sent = sum(link.counters.sent for link in links)
        recv = sum(link.counters.received for link in links)
        bad = sum(link.counters.bad_data for link in links)
        span = wall - last_wall
        print(
            f"stats: sim t {swarm.sim_time:.1f} s, cpu {100 * (cpu - last_cpu) / span:.1f} %"
            f" of one core, late ticks {swarm.late_ticks}/{swarm.ticks},"
            f" sent {(sent - last_sent) / span:.0f}/s, received {(recv - last_recv) / span:.0f}/s,"
            f" malformed {bad}",
            flush=True,
        )
        last_cpu, last_wall, last_sent, last_recv = cpu, wall, sent, recv


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return asyncio.run(_serve(args))
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _count(what: str, times: int) -> int:
    if not isinstance(times, int) or times < 0:
        raise ValueError(f"{what}: {times!r} is not a whole number >= 0")
    return times
