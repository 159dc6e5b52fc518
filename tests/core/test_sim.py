"""The kinematic swarm simulator: limits, noise, metrics, and the paper policy's quality."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from flight import Mode
from flight.overlap import overlap_matrix
from flight.planner import Rule
from flight.scenario import DroneSpec, Scenario, ScenarioError, SimSettings
from flight.sim import RunResult, evaluate, simulate_run

BASE = Scenario()
D_R = BASE.planner.drone_radius_m


def _with_sim(**changes: object) -> Scenario:
    return dataclasses.replace(BASE, sim=dataclasses.replace(BASE.sim, **changes)).validate()  # type: ignore[arg-type]


def _velocities(run: RunResult) -> np.ndarray:
    return np.diff(run.positions, axis=0) / run.dt_s  # (T-1, N, 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_speed_never_exceeds_the_cruise_speed(seed: int) -> None:
    run = simulate_run(BASE, seed)
    speed = np.linalg.norm(_velocities(run), axis=2)
    assert speed.max() <= BASE.planner.speed_mps * (1 + 1e-9)
    assert speed.max() > 0.99 * BASE.planner.speed_mps  # they do cruise at full speed


def test_a_slower_cruise_speed_is_respected() -> None:
    sc = dataclasses.replace(BASE, planner=dataclasses.replace(BASE.planner, speed_mps=0.4))
    run = simulate_run(sc.validate(), 0)
    assert np.linalg.norm(_velocities(run), axis=2).max() <= 0.4 * (1 + 1e-9)


def test_the_acceleration_limit_is_respected() -> None:
    limit = 0.8
    run = simulate_run(_with_sim(accel_limit_mps2=limit), 0)
    v = _velocities(run)
    v = np.concatenate([np.zeros((1,) + v.shape[1:]), v])  # they start at rest
    accel = np.linalg.norm(np.diff(v, axis=0), axis=2) / run.dt_s
    assert accel.max() <= limit * (1 + 1e-6)
    unlimited = simulate_run(BASE, 0)
    v_u = np.concatenate([np.zeros((1,) + unlimited.positions.shape[1:]), _velocities(unlimited)])
    assert (np.linalg.norm(np.diff(v_u, axis=0), axis=2) / run.dt_s).max() > 2 * limit


def test_noise_applies_to_shared_positions_not_to_the_truth() -> None:
    noisy = simulate_run(_with_sim(position_noise_m=0.3), 0, policy="straight")
    clean = simulate_run(BASE, 0, policy="straight")
    # The truth moves only by commanded velocities: no jump is larger than speed * dt,
    # although the shared positions scatter by 0.3 m (six times a step).
    steps = np.linalg.norm(np.diff(noisy.positions, axis=0), axis=2)
    assert steps.max() <= BASE.planner.speed_mps * noisy.dt_s * (1 + 1e-9)
    np.testing.assert_array_equal(noisy.positions[0], clean.positions[0])
    # And the noise does reach the drones: they fly differently on what they were told.
    n = min(len(noisy.positions), len(clean.positions))
    assert not np.allclose(noisy.positions[:n], clean.positions[:n])


def test_runs_are_reproducible_from_the_seed() -> None:
    a, b = simulate_run(BASE, 4), simulate_run(BASE, 4)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.modes == b.modes and a.overlap_frames == b.overlap_frames
    c = simulate_run(BASE, 5)
    assert [d.start for d in c.drones] != [d.start for d in a.drones]


@pytest.mark.parametrize("seed", [0, 3, 7])
def test_metrics_are_consistent_with_the_trajectories(seed: int) -> None:
    run = simulate_run(BASE, seed)
    n = len(run.drones)
    starts = np.array([d.start for d in run.drones])
    dests = np.array([d.destination for d in run.drones])
    np.testing.assert_array_equal(run.positions[0], starts)
    flown = np.linalg.norm(np.diff(run.positions, axis=0), axis=2).sum(axis=0)
    np.testing.assert_allclose(run.flown_m, flown, rtol=1e-9, atol=1e-9)
    assert (run.added_distance_m >= -1e-9).all()
    assert len(run.added_distance_m) == int(run.detoured.sum())
    final = run.positions[-1]
    tol = BASE.planner.arrival_tolerance_m
    for k in range(n):
        if run.arrived[k]:
            assert np.linalg.norm(final[k] - dests[k]) <= tol + 1e-9
    log = np.array([[m.value for m in row] for row in run.modes])  # (T, N), row 0: before
    np.testing.assert_allclose(run.wait_s, (log[1:] == Mode.WAIT.value).sum(axis=0) * run.dt_s)
    assert (run.detoured == (log[1:] == Mode.DETOUR.value).any(axis=0)).all()
    assert len(run.waited_s) == int((run.wait_s > 0).sum())
    assert run.times[-1] == pytest.approx(run.sim_seconds)
    assert run.times.shape[0] == run.positions.shape[0] == len(run.modes)
    # The overlap count is the frames whose image (judged like the metric) has any pair.
    judged = np.array(
        [
            np.triu(overlap_matrix(p, BASE.camera, D_R, 0.0, BASE.planner.silhouette), 1).any()
            for p in run.positions[1:]
        ]
    )
    assert run.startup_overlaps == [] and run.overlap_frames == int(judged.sum())
    assert run.deadlock == (not bool((run.arrived | run.blocked).all()))


def test_the_straight_baseline_overlaps_where_the_paper_policy_does_not() -> None:
    seeds = range(8)
    shown = []
    for seed in seeds:
        straight = simulate_run(BASE, seed, policy="straight", record=False)
        if straight.overlap_frames > 0:
            paper = simulate_run(BASE, seed, policy="paper", record=False)
            assert paper.overlap_frames == 0, seed
            shown.append(seed)
            assert straight.detoured.sum() == 0 and straight.wait_s.sum() == 0
    assert len(shown) >= 3, shown  # the comparison is not vacuous


@functools.cache
def _thirty_seeds() -> dict[str, object]:
    return evaluate(BASE, 30, 0, "paper").summary()


def test_the_paper_policy_has_no_overlap_frames_over_30_seeds() -> None:
    summary = _thirty_seeds()
    assert summary["overlap_frames"] == 0
    assert summary["deadlocks"] == 0
    assert summary["runs"] == 30 and summary["drones"] == 8


def test_the_paper_policy_brings_every_drone_home_over_30_seeds() -> None:
    summary = _thirty_seeds()
    assert summary["arrived_fraction"] == 1.0
    assert summary["destination_blocked"] == 0


@pytest.mark.parametrize("seed", [262, 779])
def test_seeds_found_by_the_quality_benchmark_have_no_overlap(seed: int) -> None:
    """benchmarks/paper_quality.py --seeds 1000 found these; kept here as regressions."""
    run = simulate_run(BASE, seed, record=False)
    assert run.overlap_frames == 0
    assert run.arrived.all()


# The drones of seed 13 of the default scenario, fixed here so the case outlives changes to
# the random draw.
SEED_13 = (
    DroneSpec(
        1,
        (2.1887855220995185, 11.631815089592354, 5.244093595137368),
        (1.422901335724701, 12.456564133090176, 2.120509985501296),
    ),
    DroneSpec(
        2,
        (-1.4313218315011405, 6.963196746310528, 5.785863121784253),
        (0.5938659142006273, 12.303771666749519, 2.4693462953732674),
    ),
    DroneSpec(
        3,
        (0.6827501462826113, 6.515784521757798, 5.641628712263351),
        (-1.6613910300364783, 9.801370333900238, 4.889309242879184),
    ),
    DroneSpec(
        4,
        (2.9088208514253324, 8.217779624997023, 5.2546444921559186),
        (1.4353782731684603, 8.424209059536913, 2.2958474951656207),
    ),
    DroneSpec(
        5,
        (-2.5055523367121504, 9.129680283820528, 5.27081509897923),
        (2.750809916475882, 10.458027925095749, 3.8231318403170613),
    ),
    DroneSpec(
        6,
        (-0.5476000038613584, 9.606498243121862, 2.4681595339002653),
        (0.6274793282240649, 10.9816185473715, 4.976587315333077),
    ),
    DroneSpec(
        7,
        (1.8840391155006708, 9.487204449995073, 2.9931167795466878),
        (0.3094044075830693, 12.070949119022126, 5.782850247600321),
    ),
    DroneSpec(
        8,
        (1.6601169360052106, 12.375369735137376, 4.153372936305161),
        (0.17887189649803314, 10.425861275552442, 2.6423730732070476),
    ),
)


def test_a_run_that_ends_stuck_is_not_reported_as_clean() -> None:
    """Either every drone arrives, or the run counts as a deadlock: two drones each holding
    in the other's destination will never move, and "blocked" must not hide that."""
    sc = Scenario(drones=SEED_13, sim=SimSettings(max_time_s=60.0)).validate()
    run = simulate_run(sc, 0, record=False)
    stuck = {
        (d.drone_id, r.opponent)
        for d, r, a in zip(run.drones, run.last_reasons, run.arrived, strict=True)
        if not a and r.rule == Rule.DESTINATION_BLOCKED
    }
    assert run.arrived.all() or run.deadlock, sorted(stuck)


def test_fixed_drones_are_flown_as_given() -> None:
    drones = (DroneSpec(7, (-2.0, 8.0, 3.0), (2.0, 8.0, 3.0)),)
    run = simulate_run(Scenario(drones=drones).validate(), 0)
    assert run.drones == drones and run.arrived.all()
    assert run.flown_m[0] == pytest.approx(4.0, abs=BASE.planner.arrival_tolerance_m + 1e-9)
    assert not run.detoured.any() and run.wait_s.sum() == 0


def test_the_time_limit_ends_a_run_and_counts_it() -> None:
    drones = (DroneSpec(1, (-3.0, 8.0, 3.0), (3.0, 8.0, 3.0)),)
    run = simulate_run(Scenario(drones=drones, sim=SimSettings(max_time_s=2.0)).validate(), 0)
    assert run.sim_seconds == pytest.approx(2.0) and run.deadlock and not run.arrived.any()


def test_an_unknown_policy_is_refused() -> None:
    with pytest.raises(ScenarioError, match="policy must be one of"):
        simulate_run(BASE, 0, policy="random")  # type: ignore[arg-type]


# -- position error (issue 11) ----------------------------------------------------------------


def _with_gnss(**sim: object) -> Scenario:
    base = Scenario()
    return dataclasses.replace(base, sim=dataclasses.replace(base.sim, gnss_bias_h_m=1.0, **sim))


def test_under_gnss_bias_overlaps_are_counted_on_the_true_positions() -> None:
    scenario = _with_gnss()
    run = simulate_run(scenario, 1, record=True)
    assert run.image_error_px.max() > 50  # what the drones share is far off the truth
    # recount from the recorded true positions, with the simulator's start-up excuse
    excused = None
    frames = 0
    for k, p in enumerate(run.positions):
        ov = np.triu(
            overlap_matrix(
                p,
                scenario.camera,
                scenario.planner.drone_radius_m,
                0.0,
                scenario.planner.silhouette,
            ),
            1,
        )
        excused = ov if excused is None else excused & ov
        if k > 0 and (ov & ~excused).any():
            frames += 1
    assert frames == run.overlap_frames > 0


def test_with_camera_feedback_the_shared_positions_are_close_to_the_truth_in_the_image() -> None:
    run = simulate_run(_with_gnss(camera_feedback=True), 1, record=False)
    plain = simulate_run(_with_gnss(), 1, record=False)
    assert run.camera_fraction is not None and run.camera_fraction > 0.95
    assert run.image_error_px.max() < 10 < 50 < plain.image_error_px.max()
    assert run.overlap_frames == 0


def test_without_measurements_the_drones_fall_back_to_gnss_and_hold_rather_than_overlap() -> None:
    run = simulate_run(_with_gnss(camera_feedback=True, camera_miss_rate=0.99), 2, record=False)
    assert run.camera_fraction is not None and run.camera_fraction < 0.3
    assert run.overlap_frames == 0
    assert run.held_uncertain.any()


def test_shared_sigmas_widen_the_areas_and_too_uncertain_drones_hold() -> None:
    run = simulate_run(_with_gnss(share_uncertainty=True), 0, record=False)
    assert run.overlap_frames == 0
    assert run.held_uncertain.sum() >= 4 and run.deadlock  # a stalemate, reported
    assert run.sim_seconds < Scenario().sim.max_time_s


def test_a_run_without_position_error_is_not_changed_by_the_gnss_settings() -> None:
    base = Scenario()
    off = dataclasses.replace(
        base, sim=dataclasses.replace(base.sim, gnss_tau_s=5.0, camera_latency_s=0.3)
    )
    a, b = simulate_run(base, 4, record=True), simulate_run(off, 4, record=True)
    assert np.array_equal(a.positions, b.positions) and a.overlap_frames == b.overlap_frames


def test_with_position_error_an_arrived_drone_holds_where_it_arrived_as_a_runner_does() -> None:
    # Seed 2: one drone ends blocked beside an arrived neighbour. Re-planned after arriving, a
    # drone whose shared position wanders by the camera's noise left its 5 cm tolerance and
    # flew back, again and again; a runner holds at its destination once it has arrived.
    run = simulate_run(_with_gnss(camera_feedback=True), 2, record=True)
    modes = np.array([[m == Mode.ARRIVED for m in row] for row in run.modes])  # (T, N)
    first = modes.argmax(axis=0)
    moved = 0
    for k in np.nonzero(run.arrived)[0]:
        assert modes[first[k]:, k].all()
        moved += int(np.abs(run.positions[first[k] + 1:, k] - run.positions[first[k], k]).max() > 0)
    assert moved == 0 and run.arrived.sum() >= 6
    assert run.blocked.any() and not run.deadlock
