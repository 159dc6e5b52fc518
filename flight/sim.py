"""A kinematic swarm simulator that runs the planner the runners fly (pure: no I/O, no clock).

Fixed time step; each step every drone publishes its state, plans with :func:`plan_swarm`
(the same code a runner calls through :func:`plan_step`), and moves by its command within the
velocity limit and, optionally, an acceleration limit. Optional Gaussian noise is added to the
positions drones *share* (what GNSS would report), never to the truth the metrics judge.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from flight._state import DroneState, Mode
from flight.overlap import overlap_matrix
from flight.planner import Command, PlannerMemory, PlannerParams, Reason, Rule, plan_swarm
from flight.scenario import DroneSpec, Scenario, ScenarioError, random_drones

Policy = Literal["paper", "straight"]
POLICIES: tuple[Policy, ...] = ("paper", "straight")


@dataclass
class RunResult:
    """One simulated run: trajectories, modes and the metrics of the paper's evaluation."""

    seed: int
    policy: Policy
    drones: tuple[DroneSpec, ...]
    dt_s: float
    times: np.ndarray  # (T,)
    positions: np.ndarray  # (T, N, 3) true positions
    modes: list[list[Mode]]  # (T, N)
    overlap_frames: int  # steps at which any pair overlaps, after start-up resolution
    overlap_pairs: np.ndarray  # (T, N, N) bool, the image overlaps judged (same rule)
    arrived: np.ndarray  # (N,) bool
    blocked: np.ndarray  # (N,) bool: ended holding with "destination blocked"
    deadlock: bool  # hit the time limit with drones neither arrived nor blocked
    flown_m: np.ndarray  # (N,)
    straight_m: np.ndarray  # (N,)
    detoured: np.ndarray  # (N,) bool
    wait_s: np.ndarray  # (N,) total time spent waiting
    startup_overlaps: list[tuple[int, int]] = field(default_factory=list)
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    last_reasons: list[Reason] = field(default_factory=list)

    @property
    def added_distance_m(self) -> np.ndarray:
        return np.asarray((self.flown_m - self.straight_m)[self.detoured])

    @property
    def waited_s(self) -> np.ndarray:
        return np.asarray(self.wait_s[self.wait_s > 0])


def simulate_run(
    scenario: Scenario,
    seed: int,
    policy: Policy = "paper",
    drones: tuple[DroneSpec, ...] | None = None,
    record: bool = True,
) -> RunResult:
    """Simulate one run of ``scenario``; random drones from ``seed`` unless given."""
    if policy not in POLICIES:
        raise ScenarioError(f"policy must be one of {POLICIES}, got {policy!r}")
    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    if drones is None:
        drones = scenario.drones or random_drones(scenario, scenario.sim.drones, rng)
    cam, params, sim = scenario.camera, scenario.planner, scenario.sim
    n = len(drones)
    dt = sim.dt_s
    # The planner's look-ahead steps in control periods of the simulator.
    params = _with_period(params, dt)
    ids = [d.drone_id for d in drones]
    index = {i: k for k, i in enumerate(ids)}  # drone id -> row
    pos = np.array([d.start for d in drones], dtype=np.float64)
    dest = np.array([d.destination for d in drones], dtype=np.float64)
    vel = np.zeros((n, 3))
    memories = [PlannerMemory() for _ in range(n)]
    modes = [Mode.CRUISE] * n
    steps = int(math.ceil(sim.max_time_s / dt))
    flown = np.zeros(n)
    detoured = np.zeros(n, dtype=bool)
    wait = np.zeros(n)
    arrived = np.zeros(n, dtype=bool)
    traj = [pos.copy()] if record else []
    mode_log: list[list[Mode]] = [list(modes)] if record else []
    times = [0.0]

    def judge(p: np.ndarray) -> np.ndarray:
        return overlap_matrix(p, cam, params.drone_radius_m, 0.0, params.silhouette)

    ov = judge(pos)
    excused = np.triu(ov, 1)  # start-up overlaps are excused until they first clear
    startup = [(ids[int(i)], ids[int(j)]) for i, j in zip(*np.nonzero(excused), strict=True)]
    overlap_log = [ov] if record else []
    overlap_frames = 0
    last_cmds: list[Command] = []
    t = 0.0
    for seq in range(steps):
        shared = pos
        if sim.position_noise_m > 0:
            shared = pos + rng.normal(0.0, sim.position_noise_m, size=pos.shape)
        states = [
            DroneState(ids[k], seq, t, _v(shared[k]), _v(vel[k]), _v(dest[k]), modes[k])
            for k in range(n)
        ]
        if policy == "paper":
            out = plan_swarm(states, cam, params, memories, t)
            cmds = [c for c, _ in out]
            memories = [m for _, m in out]
        else:
            cmds = [
                _straight(states[k], params.speed_mps, dt, params.arrival_tolerance_m)
                for k in range(n)
            ]
        last_cmds = cmds
        want = np.array([c.velocity for c in cmds], dtype=np.float64)
        want = _limit_speed(want, params.speed_mps)
        if sim.accel_limit_mps2 is not None:
            dv = want - vel
            dv = _limit_speed(dv, sim.accel_limit_mps2 * dt)
            want = vel + dv
        step = want * dt
        pos = pos + step
        vel = want
        flown += np.linalg.norm(step, axis=1)
        modes = [c.mode for c in cmds]
        for k, c in enumerate(cmds):
            if c.mode == Mode.DETOUR:
                detoured[k] = True
            elif c.mode == Mode.WAIT:
                wait[k] += dt
        t += dt
        ov = judge(pos)
        excused &= np.triu(ov, 1)
        if (np.triu(ov, 1) & ~excused).any():
            overlap_frames += 1
        arrived = np.linalg.norm(dest - pos, axis=1) <= params.arrival_tolerance_m + 1e-9
        if record:
            traj.append(pos.copy())
            mode_log.append(list(modes))
            overlap_log.append(ov)
            times.append(t)
        if (arrived | _genuinely_blocked(cmds, modes, index)).all():
            break
    blocked = _genuinely_blocked(last_cmds, modes, index) & ~arrived
    # Against the straight line to where the drone actually stopped: a drone that arrives
    # stops within the arrival tolerance of its destination, on whichever side it came from.
    straight = np.linalg.norm(pos - np.array([d.start for d in drones]), axis=1)
    return RunResult(
        seed=seed,
        policy=policy,
        drones=drones,
        dt_s=dt,
        times=np.array(times),
        positions=np.array(traj) if record else pos[None],
        modes=mode_log,
        overlap_frames=overlap_frames,
        overlap_pairs=np.array(overlap_log) if record else np.zeros((0, n, n), bool),
        arrived=arrived,
        blocked=blocked,
        deadlock=not bool((arrived | blocked).all()),
        flown_m=flown,
        straight_m=straight,
        detoured=detoured,
        wait_s=wait,
        startup_overlaps=startup,
        sim_seconds=t,
        wall_seconds=time.perf_counter() - wall0,
        last_reasons=[c.reason for c in last_cmds],
    )


def _genuinely_blocked(
    cmds: list[Command], modes: list[Mode], index: dict[int, int]
) -> np.ndarray:
    """Drones holding because their destination lies in the no-entry area of a drone that has
    arrived and will stay: reported as blocked, not as a deadlock. A drone held up by one that
    is only holding or waiting is not blocked: if the run ends that way, it is a deadlock."""
    out = np.zeros(len(modes), dtype=bool)
    for k, c in enumerate(cmds):
        if c.reason.rule == Rule.DESTINATION_BLOCKED and c.reason.opponent in index:
            out[k] = modes[index[c.reason.opponent]] == Mode.ARRIVED
    return out


def _with_period(params: PlannerParams, dt: float) -> PlannerParams:
    return replace(params, control_period_s=dt).validate()


def _straight(state: DroneState, speed: float, dt: float, tol: float) -> Command:
    """The baseline: fly straight, no avoidance at all."""
    p = np.array(state.position)
    d = np.array(state.destination) - p
    dist = float(np.linalg.norm(d))
    if dist <= tol:
        return Command((0.0, 0.0, 0.0), Mode.ARRIVED, Reason(Rule.ARRIVED))
    v = d / dist * min(speed, dist / dt)
    return Command(_v(v), Mode.CRUISE, Reason(Rule.PATH_CLEAR))


def _limit_speed(v: np.ndarray, limit: float) -> np.ndarray:
    s = np.linalg.norm(v, axis=1, keepdims=True)
    scale = np.where(s > limit, limit / np.maximum(s, 1e-12), 1.0)
    return np.asarray(v * scale)


def _v(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass
class Evaluation:
    """Metrics over several runs, as ``flight simulate --json`` writes them."""

    runs: list[RunResult]
    policy: Policy
    seed: int

    def summary(self) -> dict[str, object]:
        added = (
            np.concatenate([r.added_distance_m for r in self.runs]) if self.runs else np.zeros(0)
        )
        waits = np.concatenate([r.waited_s for r in self.runs]) if self.runs else np.zeros(0)
        n_drones = sum(len(r.drones) for r in self.runs)
        return {
            "runs": len(self.runs),
            "drones": len(self.runs[0].drones) if self.runs else 0,
            "policy": self.policy,
            "seed": self.seed,
            "overlap_frames": int(sum(r.overlap_frames for r in self.runs)),
            "arrived_fraction": float(
                sum(int(r.arrived.sum()) for r in self.runs) / max(n_drones, 1)
            ),
            "deadlocks": int(sum(r.deadlock for r in self.runs)),
            "destination_blocked": int(sum(int(r.blocked.sum()) for r in self.runs)),
            "startup_overlaps": int(sum(len(r.startup_overlaps) for r in self.runs)),
            "added_distance_m": [round(float(a), 6) for a in added],
            "wait_time_s": [round(float(w), 6) for w in waits],
            "detoured_fraction": float(
                sum(int(r.detoured.sum()) for r in self.runs) / max(n_drones, 1)
            ),
            "added_distance_under_1m_fraction": float(np.mean(added < 1.0)) if added.size else None,
            "wait_within_1s_fraction": float(np.mean(waits <= 1.0 + 1e-9)) if waits.size else None,
            "sim_seconds": float(sum(r.sim_seconds for r in self.runs)),
            "wall_seconds": float(sum(r.wall_seconds for r in self.runs)),
        }


def evaluate(
    scenario: Scenario,
    runs: int,
    seed: int,
    policy: Policy = "paper",
    record: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> Evaluation:
    """``runs`` independent runs; run k draws its drones from seed ``seed + k``."""
    results = []
    for k in range(runs):
        results.append(simulate_run(scenario, seed + k, policy, record=record))
        if progress is not None:
            progress(k + 1, runs)
    return Evaluation(results, policy, seed)
