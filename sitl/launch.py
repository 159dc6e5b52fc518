"""Start and stop a swarm of headless vehicles as background processes: real PX4 SITL or the
built-in simulator.

A run directory holds a state file naming every process this module started, with the
kernel's start time of each. ``down`` signals a PID only while it is still that very process
(same start time), so a reused PID or a process someone else started is never touched.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sitl import _px4
from sitl._model import Geodetic
from sitl._px4 import NO_PX4_REASON, Px4NotFound
from sitl.conventions import PX4_LOCAL_PORT_BASE, PX4_REMOTE_PORT_BASE, shares_port
from sitl.vehicle_sim import default_starts

STATE_FILE = "sitl-state.json"
RUN_DIR_ENV = "SITL_RUN_DIR"
_PREARM_CHECK = 0x10000000

__all__ = [
    "NO_PX4_REASON",
    "DownReport",
    "LaunchError",
    "ProcessRecord",
    "Px4NotFound",
    "RunState",
    "default_run_dir",
    "down",
    "read_state",
    "up_builtin",
    "up_px4",
    "wait_ready",
]


class LaunchError(Exception):
    """The swarm could not be started (the message says which vehicle and why)."""


def default_run_dir() -> Path:
    return Path(os.environ.get(RUN_DIR_ENV, "out/sitl"))


@dataclass(frozen=True)
class ProcessRecord:
    pid: int
    start_ticks: int
    """Field 22 of ``/proc/<pid>/stat``: when the kernel started it (clock ticks since boot)."""
    role: str
    argv: list[str]


@dataclass(frozen=True)
class Endpoint:
    sys_id: int
    url: str
    """How a MAVSDK client reaches this vehicle."""
    remote_port: int
    """Where the vehicle sends its telemetry."""


@dataclass
class RunState:
    backend: str
    drones: int
    processes: list[ProcessRecord]
    endpoints: list[Endpoint]
    truth: str | None = None
    created: float = field(default_factory=time.time)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @classmethod
    def from_json(cls, text: str) -> RunState:
        raw = json.loads(text)
        return cls(
            backend=str(raw["backend"]),
            drones=int(raw["drones"]),
            processes=[ProcessRecord(**p) for p in raw["processes"]],
            endpoints=[Endpoint(**e) for e in raw["endpoints"]],
            truth=raw.get("truth"),
            created=float(raw.get("created", 0.0)),
        )


# -- processes ---------------------------------------------------------------------------------


def process_start_ticks(pid: int) -> int | None:
    """When the kernel started ``pid`` (None if there is no such live process)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may hold spaces and parentheses: split after the last ')'.
    fields = stat[stat.rindex(")") + 2 :].split()
    if fields[0] in ("Z", "X"):
        return None  # exited, only waiting to be reaped
    return int(fields[19])


def _is_ours(rec: ProcessRecord) -> bool:
    return process_start_ticks(rec.pid) == rec.start_ticks


def _reap(pid: int) -> None:
    # Only our own children can be reaped; anyone else's are reaped by their parent.
    with contextlib.suppress(ChildProcessError, OSError):
        os.waitpid(pid, os.WNOHANG)


def _spawn(
    argv: Sequence[str], *, cwd: Path, env: Mapping[str, str], log: Path, role: str
) -> ProcessRecord:
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("ab") as out:
        proc = subprocess.Popen(
            list(argv),
            cwd=cwd,
            env=dict(env),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # a Ctrl-C in the launching terminal must not hit them
            close_fds=True,
        )
    ticks = process_start_ticks(proc.pid)
    if ticks is None:
        proc.wait()
        raise LaunchError(f"{role} exited at once (code {proc.returncode}); see {log}")
    return ProcessRecord(proc.pid, ticks, role, list(argv))


# -- state file --------------------------------------------------------------------------------


def state_path(run_dir: Path) -> Path:
    return run_dir / STATE_FILE


def read_state(run_dir: Path) -> RunState | None:
    path = state_path(run_dir)
    try:
        return RunState.from_json(path.read_text())
    except FileNotFoundError:
        return None
    except (ValueError, KeyError, TypeError) as exc:
        raise LaunchError(f"state file {path} is corrupt ({exc}); remove it by hand") from exc


def _write_state(run_dir: Path, state: RunState) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    tmp = state_path(run_dir).with_suffix(".tmp")
    tmp.write_text(state.to_json())
    tmp.replace(state_path(run_dir))


def _refuse_if_running(run_dir: Path) -> None:
    state = read_state(run_dir)
    if state is not None and any(_is_ours(p) for p in state.processes):
        raise LaunchError(
            f"a {state.backend} swarm of {state.drones} is already running from {run_dir};"
            f" stop it first with `python -m sitl down --run-dir {run_dir}`"
        )


# -- readiness ---------------------------------------------------------------------------------


def wait_ready(  # noqa: C901 - one wait loop: heartbeats, pre-arm checks, dead processes, timeout
    endpoints: Sequence[Endpoint],
    timeout_s: float,
    *,
    processes: Sequence[ProcessRecord] = (),
) -> list[str]:
    """Listen where each vehicle sends until every one has sent a heartbeat and reports its
    pre-arm checks passed (ready to arm). Returns warnings for vehicles that could not be
    checked (their port already taken by a client). Raises LaunchError on timeout or if a
    process died."""
    from pymavlink.dialects.v20 import common as mavlink

    by_port: dict[int, set[int]] = {}
    for ep in endpoints:
        by_port.setdefault(ep.remote_port, set()).add(ep.sys_id)
    socks: dict[socket.socket, tuple[int, Any]] = {}
    warnings: list[str] = []
    pending: dict[int, str] = {}
    try:
        for port, ids in by_port.items():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
            except OSError as exc:
                s.close()
                warnings.append(
                    f"cannot check vehicles {sorted(ids)}: UDP port {port} is in use ({exc})"
                )
                continue
            parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            socks[s] = (port, parser)
            for sid in ids:
                pending[sid] = "no heartbeat"
        deadline = time.monotonic() + timeout_s
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                detail = "; ".join(f"vehicle {sid}: {why}" for sid, why in sorted(pending.items()))
                raise LaunchError(f"not ready to arm within {timeout_s:g} s: {detail}")
            for rec in processes:
                if not _is_ours(rec):
                    raise LaunchError(f"{rec.role} (pid {rec.pid}) died while starting")
            readable, _, _ = select.select(list(socks), [], [], min(left, 0.5))
            for s in readable:
                data = s.recv(65536)
                _, parser = socks[s]
                for msg in parser.parse_buffer(data) or []:
                    sid = msg.get_srcSystem()
                    if sid not in pending or msg.get_srcComponent() != 1:
                        continue
                    kind = msg.get_type()
                    if kind == "HEARTBEAT" and pending[sid] == "no heartbeat":
                        pending[sid] = "heartbeat but pre-arm checks not passed"
                    elif (
                        kind == "SYS_STATUS"
                        and pending[sid] != "no heartbeat"
                        and msg.onboard_control_sensors_health & _PREARM_CHECK
                    ):
                        del pending[sid]
    finally:
        for s in socks:
            s.close()
    return warnings


# -- up ----------------------------------------------------------------------------------------


def _check_starts(count: int, starts: Sequence[Geodetic] | None) -> list[Geodetic]:
    if not 1 <= count <= 64:
        raise LaunchError(f"drone count {count} is not in [1, 64]")
    if starts is None:
        return default_starts(count)
    if len(starts) != count:
        raise LaunchError(f"{len(starts)} start positions given for {count} drones")
    return list(starts)


def up_builtin(  # noqa: PLR0913 - keyword-only launch options of `sitl up`, each with a default
    count: int,
    *,
    starts: Sequence[Geodetic] | None = None,
    run_dir: Path | None = None,
    speed: float = 1.0,
    truth: Path | None = None,
    local_port_base: int = PX4_LOCAL_PORT_BASE,
    remote_port_base: int = PX4_REMOTE_PORT_BASE,
    gcs: bool = False,
    noise: bool = True,
    ready_delay_s: float = 5.0,
    ready_timeout_s: float = 30.0,
    extra_args: Sequence[str] = (),
    gnss_bias_m: float = 0.0,
) -> tuple[RunState, list[str]]:
    """Start the built-in simulator with ``count`` vehicles in one background process.

    ``gnss_bias_m`` > 0 biases every vehicle's reported position like a GNSS receiver of that
    sigma (``python -m sitl sim --gnss-bias``); the truth file stays true."""
    run_dir = run_dir if run_dir is not None else default_run_dir()
    starts = _check_starts(count, starts)
    if not (math.isfinite(speed) and 0.5 <= speed <= 50.0):
        raise LaunchError(
            f"speed factor {speed!r} is not in [0.5, 50]"
            " (below 0.5, MAVSDK's 3 s heartbeat timeout drops the link)"
        )
    _refuse_if_running(run_dir)
    argv = [
        sys.executable, "-m", "sitl", "sim",
        "--drones", str(count),
        "--speed", f"{speed:g}",
        "--ready-delay", f"{ready_delay_s:g}",
        "--local-port-base", str(local_port_base),
        "--remote-port-base", str(remote_port_base),
        "--starts", *(f"{s.lat_deg:.9f},{s.lon_deg:.9f},{s.alt_amsl_m:.3f}" for s in starts),
    ]  # fmt: skip
    if truth is not None:
        argv += ["--truth", str(truth.resolve())]
    if gcs:
        argv.append("--gcs")
    if not noise:
        argv.append("--no-noise")
    if not (math.isfinite(gnss_bias_m) and 0.0 <= gnss_bias_m <= 100.0):
        raise LaunchError(f"GNSS bias {gnss_bias_m!r} m is not in [0, 100] m")
    if gnss_bias_m > 0:
        argv += ["--gnss-bias", f"{gnss_bias_m:g}"]
    argv += list(extra_args)
    endpoints = []
    for k in range(count):
        remote = remote_port_base + k if k < 10 else remote_port_base + 9
        url = (
            f"udpin://0.0.0.0:{remote}" if not shares_port(k, count)
            else f"udpout://127.0.0.1:{local_port_base + k}"
        )  # fmt: skip
        endpoints.append(Endpoint(k + 1, url, remote))
    env = dict(os.environ)
    # The child must import this very package, wherever the caller runs from.
    package_root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_root, env.get("PYTHONPATH")]))
    rec = _spawn(argv, cwd=Path.cwd(), env=env, log=run_dir / "simulator.log", role="simulator")
    state = RunState("builtin", count, [rec], endpoints, str(truth) if truth else None)
    _write_state(run_dir, state)
    try:
        warnings = wait_ready(endpoints, ready_timeout_s, processes=[rec])
    except BaseException:  # not ready, or Ctrl-C while waiting: leave nothing running
        down(run_dir)
        raise
    return state, warnings


def up_px4(  # noqa: PLR0913 - keyword-only launch options of `sitl up --px4`, each with a default
    count: int,
    *,
    px4_dir: str | os.PathLike[str] | None = None,
    starts: Sequence[Geodetic] | None = None,
    run_dir: Path | None = None,
    speed: float | None = None,
    params: Mapping[str, float | int] | None = None,
    extra_env: Mapping[str, str] | None = None,
    ready_timeout_s: float = 60.0,
    remote_port_base: int = PX4_REMOTE_PORT_BASE,
    first_instance: int = 0,
) -> tuple[RunState, list[str]]:
    """Start ``count`` headless PX4 SIH instances from the build at ``px4_dir`` (or $PX4_DIR).

    ``remote_port_base`` is only where readiness is checked: PX4 itself always sends to
    14540+k (14549 from k = 10 on); a stand-in build used in tests may be told otherwise.
    ``first_instance``: the instances are k = first_instance ... first_instance+count-1 (their
    ports, working directories and system ids k+1), so a second swarm can run beside one
    started from 0.
    """
    if not 0 <= first_instance <= 200:
        raise LaunchError(f"first PX4 instance {first_instance} is not in [0, 200]")
    build = _px4.find_build(px4_dir)
    run_dir = run_dir if run_dir is not None else default_run_dir()
    starts = _check_starts(count, starts)
    _refuse_if_running(run_dir)
    records: list[ProcessRecord] = []
    endpoints: list[Endpoint] = []
    state = RunState("px4", count, records, endpoints)
    try:
        for i in range(count):
            k = first_instance + i
            env = _px4.instance_env(k, starts[i], speed=speed, params=params)
            env.update(extra_env or {})
            work = _px4.prepare_instance_dir(build, k)
            records.append(
                _spawn(
                    _px4.instance_command(build, k),
                    cwd=work,
                    env=env,
                    log=run_dir / f"px4-{k}.log",
                    role=f"PX4 instance {k}",
                )
            )
            _write_state(run_dir, state)  # after each start: a crash here still leaves a record
            remote = remote_port_base + k if k < 10 else remote_port_base + 9
            url = (
                f"udpin://0.0.0.0:{remote}" if not shares_port(k, first_instance + count)
                else f"udpout://127.0.0.1:{PX4_LOCAL_PORT_BASE + k}"
            )  # fmt: skip
            endpoints.append(Endpoint(k + 1, url, remote))
        _write_state(run_dir, state)
        warnings = wait_ready(endpoints, ready_timeout_s, processes=records)
    except BaseException:
        down(run_dir)
        raise
    return state, warnings


# -- down --------------------------------------------------------------------------------------


@dataclass
class DownReport:
    stopped: list[str] = field(default_factory=list)
    killed: list[str] = field(default_factory=list)
    already_gone: list[str] = field(default_factory=list)
    not_ours: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"stopped {r}" for r in self.stopped]
        out += [f"killed {r} (did not stop on SIGTERM)" for r in self.killed]
        out += [f"{r} had already exited" for r in self.already_gone]
        out += [f"left {r} alone: that PID is now another process" for r in self.not_ours]
        return out


def down(run_dir: Path | None = None, *, grace_s: float = 10.0) -> DownReport:  # noqa: C901 - one pass over the state file's processes; each branch is one process state
    """Stop every process the state file names that is still the process we started:
    SIGTERM, then SIGKILL after ``grace_s``. Removes the state file."""
    run_dir = run_dir if run_dir is not None else default_run_dir()
    report = DownReport()
    state = read_state(run_dir)
    if state is None:
        return report
    alive: list[ProcessRecord] = []
    for rec in state.processes:
        label = f"{rec.role} (pid {rec.pid})"
        ticks = process_start_ticks(rec.pid)
        if ticks is None:
            _reap(rec.pid)
            report.already_gone.append(label)
        elif ticks != rec.start_ticks:
            report.not_ours.append(label)
        else:
            with contextlib.suppress(ProcessLookupError):
                os.kill(rec.pid, signal.SIGTERM)
            alive.append(rec)
    deadline = time.monotonic() + grace_s
    while alive and time.monotonic() < deadline:
        for rec in list(alive):
            _reap(rec.pid)
            if not _is_ours(rec):
                alive.remove(rec)
                report.stopped.append(f"{rec.role} (pid {rec.pid})")
        if alive:
            time.sleep(0.05)
    for rec in alive:
        # Check once more right before the kill: the PID must still be that process.
        if _is_ours(rec):
            with contextlib.suppress(ProcessLookupError):
                os.kill(rec.pid, signal.SIGKILL)
            report.killed.append(f"{rec.role} (pid {rec.pid})")
        for _ in range(100):
            _reap(rec.pid)
            if not _is_ours(rec):
                break
            time.sleep(0.02)
    state_path(run_dir).unlink(missing_ok=True)
    return report
