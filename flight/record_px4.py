"""Record PX4 SIH's responses to the runner's commands, for calibrating the stand-in.

``PX4_DIR=<build> python -m flight.record_px4 --out tests/data/px4``

It lives in flight, not sitl, because it flies through flight's vehicle link (sitl sits below
flight). The recordings in tests/data/px4 were made when it was ``sitl.record_px4``.

Starts one headless PX4 SIH instance with the project's launcher (instance ``--instance``,
default 12, so it runs beside a swarm of instances 0 to 9; from 10 on PX4 is reached by
``udpout`` at 14580+k), connects with the runner's own link (``flight.vehicle.MavsdkVehicle``,
position streams asked for at 20 Hz, velocity NED setpoints sent every 50 ms as the runner
does, MAVSDK's own 20 Hz resend beneath), flies the manoeuvres of
:data:`sitl.calibration.MANOEUVRES` in order and writes one CSV per manoeuvre (a ``# {json}``
header line saying how it was made, then 20 Hz samples rounded to mm) and ``figures.json``.

The truth is SIH's own state: PX4 streams HIL_STATE_QUATERNION (from
``vehicle_*_groundtruth``) at 25 Hz on its SIH display link, from UDP 19450+k to 19410+k
(``etc/init.d-posix/px4-rc.mavlink``); a pymavlink listener there takes it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime
import json
import math
import os
import platform
import socket
import threading
import time
from pathlib import Path
from typing import Any

from flight.vehicle import MavsdkVehicle
from sitl import _px4, launch
from sitl.calibration import (
    HOME,
    MANOEUVRES,
    ORDER,
    SAMPLE_HZ,
    TAKEOFF_ALT_M,
    MovingPoint,
    Record,
    Recording,
    figures,
    figures_file,
    geodetic_to_ned,
)

NAN3 = (math.nan, math.nan, math.nan)


class TruthListener:
    """The latest HIL_STATE_QUATERNION from SIH, as NED about HOME (position, velocity)."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", port))
        self._sock.settimeout(0.2)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.latest: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        self.count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="truth", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            for msg in self._parser.parse_buffer(data) or []:
                if msg.get_type() != "HIL_STATE_QUATERNION":
                    continue
                pos = geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
                vel = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
                self.latest = (pos, vel)
                self.count += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self._sock.close()


class Recorder:
    def __init__(self, vehicle: Any, truth: TruthListener) -> None:
        self.vehicle = vehicle
        self.truth = truth
        self.current: Recording | None = None
        self.t0 = 0.0
        self.cmd = "wait"
        self.velocity: tuple[float, float, float] | None = None
        self.point: MovingPoint | None = None

    def sample(self) -> Record:
        v = self.vehicle
        p, u = v.position_ned, v.velocity_ned
        fix = v.position
        gpos = (
            geodetic_to_ned(fix.lat_deg, fix.lon_deg, fix.alt_amsl_m) if fix is not None else NAN3
        )
        truth = self.truth.latest
        return Record(
            t=time.monotonic() - self.t0,
            cmd=self.cmd,
            sp=self.velocity if self.velocity is not None else NAN3,
            mode=str(v.flight_mode),
            landed=str(v.landed_state),
            armed=bool(v.armed),
            pos=(p.north, p.east, p.down) if p is not None else NAN3,
            vel=(u.north, u.east, u.down) if u is not None else NAN3,
            gpos=(gpos[0], gpos[1], gpos[2]),
            truth=(truth[0][0], truth[0][1], truth[0][2]) if truth else NAN3,
            tvel=(truth[1][0], truth[1][1], truth[1][2]) if truth else NAN3,
        )

    async def tick_loop(self) -> None:
        """Every 50 ms: send the velocity setpoint (if any), then sample."""
        period = 1.0 / SAMPLE_HZ
        nxt = time.monotonic()
        while True:
            if self.velocity is not None:
                with contextlib.suppress(Exception):
                    if self.point is not None:
                        await self.vehicle.set_position_velocity_ned(
                            self.point.at(time.monotonic() - self.t0), self.velocity
                        )
                    else:
                        await self.vehicle.set_velocity_ned(*self.velocity)
            if self.current is not None:
                self.current.records.append(self.sample())
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))

    async def fly(self, name: str, header: dict[str, Any]) -> Recording:
        script = MANOEUVRES[name]
        rec = Recording(
            name, {**header, "manoeuvre": name, "script": [list(map(_j, s)) for s in script]}
        )
        events: list[list[Any]] = []
        self.t0 = time.monotonic()
        self.current = rec
        v = self.vehicle
        for t_at, what, arg in script:
            await asyncio.sleep(max(0.0, self.t0 + t_at - time.monotonic()))
            events.append([round(time.monotonic() - self.t0, 3), what])
            if what == "end":
                break
            self.cmd = what
            if what == "arm_takeoff":
                await v.arm()
                await v.takeoff(TAKEOFF_ALT_M, 30.0)
            elif what == "offboard":
                await v.start_offboard()
                self.velocity = (0.0, 0.0, 0.0)
            elif what == "vel":
                self.velocity = arg
            elif what == "pv":
                here = v.position_ned
                assert arg is not None and here is not None
                if self.point is None:
                    self.point = MovingPoint()
                self.point.command(
                    arg, time.monotonic() - self.t0, (here.north, here.east, here.down)
                )
                self.velocity = arg
            elif what == "hold":
                self.velocity, self.point = None, None
                await v.hold()
            elif what == "land":
                self.velocity, self.point = None, None
                await v.land()
        self.current = None
        rec.header["events"] = events
        return rec


def _j(x: Any) -> Any:
    return list(x) if isinstance(x, tuple) else x


def _px4_version(build: Path) -> str:
    for path in build.rglob("build_git_version.h"):
        text = path.read_text()
        tag = next((ln.split('"')[1] for ln in text.splitlines() if "PX4_GIT_TAG_STR" in ln), "")
        sha = next(
            (ln.split('"')[1] for ln in text.splitlines() if "PX4_GIT_VERSION_STR" in ln), ""
        )
        return f"{tag} ({sha[:10]})"
    return "unknown"


async def record(out: Path, px4_dir: str | None, instance: int, run_dir: Path) -> dict[str, float]:
    build = _px4.find_build(px4_dir)
    out.mkdir(parents=True, exist_ok=True)
    truth = TruthListener(19410 + instance)
    state, warnings = launch.up_px4(1, px4_dir=build, starts=[HOME], run_dir=run_dir,
                                    first_instance=instance)  # fmt: skip
    for w in warnings:
        print(f"warning: {w}")
    header = {
        "made_by": "python -m flight.record_px4 (flight/record_px4.py)",
        "px4": _px4_version(build),
        "simulator": "PX4 SIH, PX4_SIM_MODEL=sihsim_quadx, real time, default parameters",
        "instance": instance,
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "host": f"{platform.machine()}, {os.cpu_count()} cores",
        "link": "flight.vehicle.MavsdkVehicle (mavsdk.asyncio), position streams at 20 Hz",
        "setpoints": "offboard velocity NED every 50 ms while 'sp' is set; with 'pv' a "
                     "position-velocity setpoint (sitl.calibration.MovingPoint)",
        "sample_hz": SAMPLE_HZ,
        "home": [HOME.lat_deg, HOME.lon_deg, HOME.alt_amsl_m],
        "columns": {
            "t": "s since the manoeuvre's start", "cmd": "the last command given",
            "sp_*": "velocity setpoint NED, m/s", "n,e,d,vn,ve,vd": "LOCAL_POSITION_NED estimate",
            "gn,ge,gd": "GLOBAL_POSITION_INT estimate as NED about home",
            "tn..tvd": "SIH truth (HIL_STATE_QUATERNION) as NED about home",
        },
    }  # fmt: skip
    vehicle = MavsdkVehicle(state.endpoints[0].url, system_id=instance + 1, telemetry_rate_hz=20)
    recs: dict[str, Recording] = {}
    try:
        await vehicle.connect(30.0)
        await vehicle.wait_until(
            lambda: vehicle.health.armable and vehicle.position_ned is not None, 60.0
        )
        await asyncio.sleep(2.0)
        rec = Recorder(vehicle, truth)
        ticker = asyncio.create_task(rec.tick_loop())
        try:
            for name in ORDER:
                print(f"flying {name} ...", flush=True)
                recs[name] = await rec.fly(name, header)
                recs[name].write(out / f"{name}.csv")
        finally:
            ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ticker
        print(f"truth samples: {truth.count}")
    finally:
        with contextlib.suppress(Exception):
            await vehicle.close()
        for line in launch.down(run_dir).lines():
            print(line)
        truth.close()
    content = figures_file(recs)
    (out / "figures.json").write_text(json.dumps(content, indent=2) + "\n")
    figs = figures(recs)
    return figs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m flight.record_px4", description=__doc__)
    p.add_argument("--out", type=Path, default=Path("tests/data/px4"))
    p.add_argument("--px4-dir", default=None, help="PX4 build folder (default $PX4_DIR)")
    p.add_argument("--instance", type=int, default=12, help="PX4 instance index (default 12)")
    p.add_argument("--run-dir", type=Path, default=Path("/tmp/rec-px4"))
    args = p.parse_args(argv)
    figs = asyncio.run(record(args.out, args.px4_dir, args.instance, args.run_dir))
    for k, v in figs.items():
        print(f"{k:40s} {v:8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
