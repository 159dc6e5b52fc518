"""A kinematic swarm simulator that runs the planner the runners fly (pure: no I/O, no clock).

Fixed time step; each step every drone publishes its state, plans with :func:`plan_swarm`
(the same code a runner calls through :func:`plan_step`), and moves by its command within the
velocity limit and, optionally, an acceleration limit. Position error is added to the
positions drones *share*, never to the truth the metrics judge: white noise
(``position_noise_m``) or a GNSS receiver's slowly wandering bias (``gnss_*``, ``sitl.gnss``).
The drones may share their uncertainty, by which the planner widens their no-entry areas, and
may correct their positions with the camera's measurements of them (``camera_feedback``: the
camera model here, the fusion of ``flight.estimate``): see :class:`flight.scenario.SimSettings`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from flight._state import CameraMeasurement, DroneState, Mode
from flight.estimate import Estimate, FusionParams, GnssFix, fuse, fuse_recent
from flight.overlap import overlap_matrix
from flight.planner import Command, PlannerMemory, PlannerParams, Reason, Rule, plan_swarm
from flight.scenario import DroneSpec, Scenario, ScenarioError, SimSettings, random_drones
from sitl.gnss import to_camera_frame

Policy = Literal["paper", "straight"]

STALEMATE_S = 20.0
"""With position error, a run in which every drone that has not arrived has hovered for this
long without moving ends there (a deadlock), instead of at the time limit: under a GNSS error
that only wanders, nothing would change. Runs without position error end as they always did."""
BLOCKED_FOR_S = 5.0
"""With position error, the drones still flying count as blocked (and the run ends) only once
they have all been blocked this long: a shared sigma that grows for a moment (missed frames, a
stale measurement) widens an arrived neighbour's area over a destination and shrinks back.
Without error a block is geometry and lasts: the run ends at once, as it always did."""
POLICIES: tuple[Policy, ...] = ("paper", "straight")
_HOLD_ARRIVED = Command((0.0, 0.0, 0.0), Mode.ARRIVED, Reason(Rule.ARRIVED))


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
    arrived: np.ndarray  # (N,) bool; with position error: by the drone's own position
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
    end_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(N, 3) true positions where the drones' paths end (where they arrived, or at the end)."""
    image_error_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """(N,) the largest distance in the image between where each drone's shared position and
    its true position project, over the run (pixels; zeros without position error)."""
    camera_fraction: float | None = None
    """With camera feedback: the fraction of drone-steps whose shared position the camera
    corrected (the rest fell back to GNSS alone)."""
    measurements: list[CameraMeasurement] = field(default_factory=list)
    """With camera feedback and ``record``: every measurement the camera model made."""

    @property
    def miss_m(self) -> np.ndarray:
        """(N,) how far each drone's true position is from its destination at the end (where
        it arrived, by its own position, for a drone that did)."""
        dest = np.array([d.destination for d in self.drones], dtype=np.float64)
        if self.end_positions.shape != dest.shape:  # a result without end positions (a flight)
            return np.full(len(self.drones), np.nan)
        return np.asarray(np.linalg.norm(self.end_positions - dest, axis=1))

    @property
    def held_uncertain(self) -> np.ndarray:
        """(N,) drones that ended holding because their position was too uncertain."""
        return np.array([r.rule == Rule.POSITION_UNCERTAIN for r in self.last_reasons], bool)

    @property
    def added_distance_m(self) -> np.ndarray:
        return np.asarray((self.flown_m - self.straight_m)[self.detoured])

    @property
    def waited_s(self) -> np.ndarray:
        return np.asarray(self.wait_s[self.wait_s > 0])


def simulate_run(  # noqa: C901 - the simulation's one time loop; splitting it would hide the order of events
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
    errors = _PositionError(scenario, seed, ids, pos, record) if _has_error(sim) else None
    still_s = 0.0
    blocked_s = 0.0
    end_pos = np.full((n, 3), np.nan)
    end_flown = np.full(n, np.nan)
    for seq in range(steps):
        shared = pos
        if sim.position_noise_m > 0:
            shared = pos + rng.normal(0.0, sim.position_noise_m, size=pos.shape)
        if errors is None:
            states = [
                DroneState(ids[k], seq, t, _v(shared[k]), _v(vel[k]), _v(dest[k]), modes[k])
                for k in range(n)
            ]
        else:
            shared, sigma = errors.shared(seq, t, pos, shared)
            states = [
                DroneState(ids[k], seq, t, _v(shared[k]), _v(vel[k]), _v(dest[k]), modes[k],
                           sigma_h_m=float(sigma[k, 0]), sigma_v_m=float(sigma[k, 1]))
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
        if errors is not None and arrived.any():
            # As a runner does (flight.supervisor, Phase.HOLD): once arrived, a drone holds
            # at its destination and is not planned again. Re-planned, a drone whose shared
            # position wanders by the camera's noise flew back into its 5 cm tolerance over
            # and over, leaving ARRIVED each time, so a neighbour it blocked was never
            # counted blocked and the run ran to the time limit as a deadlock.
            cmds = [_HOLD_ARRIVED if a else c for c, a in zip(cmds, arrived, strict=True)]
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
        if errors is None:
            arrived = np.linalg.norm(dest - pos, axis=1) <= params.arrival_tolerance_m + 1e-9
        else:
            # A drone knows its position only as well as it shares it: it has arrived once it
            # says so (its own position within the tolerance; a runner would then hold or
            # land), however far its true position is off (``RunResult.miss_m``). Its path
            # ends there: what it flies afterwards, following its drifting estimate, is not
            # part of its mission.
            now_arrived = np.array([m == Mode.ARRIVED for m in modes], dtype=bool) & ~arrived
            end_pos[now_arrived] = pos[now_arrived]
            end_flown[now_arrived] = flown[now_arrived]
            arrived = arrived | now_arrived
        if record:
            traj.append(pos.copy())
            mode_log.append(list(modes))
            overlap_log.append(ov)
            times.append(t)
        if arrived.all():
            break
        if (arrived | _genuinely_blocked(cmds, modes, index)).all():
            blocked_s += dt
            if errors is None or blocked_s >= BLOCKED_FOR_S - 1e-9:
                break
        else:
            blocked_s = 0.0
        if errors is not None:
            # A stalemate: every drone that has not arrived hovers and none has moved for
            # STALEMATE_S (drones holding because their position is too uncertain, say).
            holding = all(m == Mode.HOLD for m, a in zip(modes, arrived, strict=True) if not a)
            still_s = still_s + dt if holding and not want.any() else 0.0
            if still_s >= STALEMATE_S:
                break
    blocked = _genuinely_blocked(last_cmds, modes, index) & ~arrived
    # Against the straight line to where the drone actually stopped: a drone that arrives
    # stops within the arrival tolerance of its destination, on whichever side it came from.
    if errors is not None:
        pos_end = np.where(arrived[:, None], end_pos, pos)
        flown = np.where(arrived, end_flown, flown)
    else:
        pos_end = pos
    straight = np.linalg.norm(pos_end - np.array([d.start for d in drones]), axis=1)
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
        end_positions=pos_end,
        image_error_px=errors.image_error_px if errors is not None else np.zeros(n),
        camera_fraction=errors.camera_fraction if errors is not None else None,
        measurements=errors.made if errors is not None else [],
    )


def _has_error(sim: SimSettings) -> bool:
    return sim.gnss().enabled or sim.share_uncertainty or sim.camera_feedback


class _PositionError:
    """What each drone shares under GNSS error: its GNSS fix (bias plus noise, from a
    generator of its own so that runs without it keep their random numbers), with its sigma
    if the drones share it, corrected by the camera's measurement with camera feedback.

    The camera model: a frame every 1 / camera_rate_hz; a drone is measured in it while its
    true position is detectable and the frame is not missed; its pixel centre is the true one
    plus Gaussian noise; the measurement arrives camera_latency_s later. Before the run the
    camera has seen the drones hovering at their starts (one measurement each, as old as the
    latency)."""

    def __init__(self, scenario: Scenario, seed: int, ids: list[int], start: np.ndarray,
                 record: bool) -> None:
        sim, cam = scenario.sim, scenario.camera
        self.cam, self.sim, self.ids, self.record = cam, sim, ids, record
        self.radius = scenario.planner.drone_radius_m
        self.silhouette = scenario.planner.silhouette
        self.model = sim.gnss()
        self.seed = seed
        self.rng = np.random.default_rng([seed, 0x6E55])
        n = len(ids)
        self.bias = self.model.initial_bias(self.rng, n)
        self.sigma = np.tile([self.model.sigma_h_m, self.model.sigma_v_m], (n, 1))
        if not (sim.share_uncertainty or sim.camera_feedback):
            self.sigma = np.zeros((n, 2))
        self.image_error_px = np.zeros(n)
        self.fusion = FusionParams(max_age_s=sim.camera_max_age_s, receiver=self.model).validate()
        self.frame_every = max(1, round(1.0 / (sim.camera_rate_hz * sim.dt_s)))
        self.history: list[np.ndarray] = []  # the GNSS fixes by step
        self.in_flight: list[tuple[float, int, int, CameraMeasurement]] = []
        self.latest: list[tuple[int, CameraMeasurement] | None] = [None] * n
        self.recent: list[list[tuple[int, CameraMeasurement]]] = [[] for _ in range(n)]
        self.made: list[CameraMeasurement] = []
        self.corrected = 0
        self.counted = 0
        self.frame = 0
        self.start = start.copy()

    def _measure(self, k: int, p: np.ndarray, stamp: float,
                 rng: np.random.Generator | None = None) -> CameraMeasurement:
        centre, radius_px = self.cam.project(p, self.radius, self.silhouette)
        noise = (self.rng if rng is None else rng).normal(0.0, self.sim.camera_sigma_px, 2)
        size = float(2 * radius_px)
        m = CameraMeasurement(
            self.ids[k], "sim", self.frame, stamp,
            (float(centre[0] + noise[0]), float(centre[1] + noise[1])), (size, size),
            self.sim.camera_sigma_px,
        )
        if self.record:
            self.made.append(m)
        return m

    def shared(self, seq: int, t: float, truth: np.ndarray, shared: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """The positions (N, 3) and sigmas (N, 2) the drones share at step ``seq``."""
        sim = self.sim
        if self.model.enabled:
            error = to_camera_frame(self.model.fix_error(self.bias, self.rng),
                                    self.cam.pose.pitch_deg)
            shared = shared + error
            self.bias = self.model.step_bias(self.bias, sim.dt_s, self.rng)
        sigma = self.sigma
        if sim.camera_feedback:
            shared, sigma = self._feedback(seq, t, truth, shared)
        true_px = self.cam.to_pixels(self.cam.normalised(truth))
        with np.errstate(divide="ignore", invalid="ignore"):
            shared_px = self.cam.to_pixels(self.cam.normalised(shared))
            off = np.hypot(*(shared_px - true_px).T)
        self.image_error_px = np.fmax(self.image_error_px, off)
        return shared, sigma

    def _feedback(self, seq: int, t: float, truth: np.ndarray, gnss: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        sim = self.sim
        n = len(self.ids)
        self.history.append(gnss.copy())
        if seq == 0:  # the camera watched the drones hover at their starts
            for k in range(n):
                self.latest[k] = (0, self._measure(k, self.start[k], -sim.camera_latency_s))
                self.recent[k] = [self.latest[k]]  # type: ignore[list-item]
            # With a latency of more than half the age bound, that one frame would be too old
            # before the first frame of the run arrives: the frames filmed in between (their
            # own generator, so that shorter latencies draw what they always drew).
            period = self.frame_every * sim.dt_s
            if 2 * sim.camera_latency_s - period > sim.camera_max_age_s:
                warm = np.random.default_rng([self.seed, 0x6E55, 1])
                stamp = -sim.camera_latency_s + period
                while stamp < -1e-9:
                    for k in range(n):
                        m = self._measure(k, self.start[k], stamp, warm)
                        self.in_flight.append((stamp + sim.camera_latency_s, 0, k, m))
                    stamp += period
        if seq % self.frame_every == 0:
            self.frame += 1
            seen = self.cam.detectable_mask(truth, self.radius, self.silhouette)
            seen &= self.rng.random(n) >= sim.camera_miss_rate
            for k in np.nonzero(seen)[0].tolist():
                m = self._measure(k, truth[k], t)
                self.in_flight.append((t + sim.camera_latency_s, seq, k, m))
        keep = []
        for item in self.in_flight:
            if item[0] <= t + 1e-9:
                self.latest[item[2]] = (item[1], item[3])
                if self.sim.camera_frames > 1:
                    self.recent[item[2]].append((item[1], item[3]))
            else:
                keep.append(item)
        self.in_flight = keep
        out = gnss.copy()
        sigma = self.sigma.copy()
        h, v = self.model.sigma_h_m, self.model.sigma_v_m
        for k in range(n):
            est = self._fused(k, GnssFix(_v(gnss[k]), h, v, t), t)
            out[k] = est.position
            sigma[k] = (est.sigma_h_m, est.sigma_v_m)
            self.corrected += est.source == "camera"
        self.counted += n
        return out, sigma

    def _fused(self, k: int, fix: GnssFix, t: float) -> Estimate:
        h, v = fix.sigma_h_m, fix.sigma_v_m
        frames = self.sim.camera_frames
        if frames > 1:
            kept = self.recent[k] = self.recent[k][-frames:]
            sightings = [(m, GnssFix(_v(self.history[i][k]), h, v, m.stamp)) for i, m in kept]
            return fuse_recent(fix, sightings, self.cam, t, self.fusion, self.ids[k])
        got = self.latest[k]
        if got is None:
            return fuse(fix, None, None, self.cam, t, self.fusion, self.ids[k])
        then = GnssFix(_v(self.history[got[0]][k]), h, v, got[1].stamp)
        return fuse(fix, then, got[1], self.cam, t, self.fusion, self.ids[k])

    @property
    def camera_fraction(self) -> float | None:
        if not self.sim.camera_feedback:
            return None
        return self.corrected / max(self.counted, 1)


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
            **self._position_error(),
        }

    def _position_error(self) -> dict[str, object]:
        """Figures of the shared positions' error, only where there is one (so that the
        summary of an error-free run is what it always was)."""
        errors = (
            np.concatenate([r.image_error_px for r in self.runs]) if self.runs else np.zeros(0)
        )
        fractions = [r.camera_fraction for r in self.runs if r.camera_fraction is not None]
        misses = np.concatenate([r.miss_m[r.arrived] for r in self.runs]) if self.runs else errors
        if not (errors.any() or fractions):
            return {}
        out: dict[str, object] = {
            "image_error_px_median": float(np.median(errors)),
            "image_error_px_max": float(errors.max()),
            "held_uncertain": int(sum(int(r.held_uncertain.sum()) for r in self.runs)),
            "arrived_miss_m_median": float(np.median(misses)) if misses.size else None,
        }
        if fractions:
            out["camera_fraction"] = float(np.mean(fractions))
        return out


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
