"""The planner's C kernels against the numpy code they replace: the same bits, always.

``flight/_kernels.c`` does the planner's hot loops (broad phase and straight-path test of every
pair, images, predicted paths, detour candidates and the detour search) with the arithmetic of
the numpy code beside them in ``flight/planner.py``. A runner flying with the C kernels and a
simulator without them (or the other way round) must decide the same, so every output is
compared exactly, not to a tolerance.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import flight.planner as planner
from flight import DroneState, Mode, Peer
from flight.camera import Camera
from flight.planner import PlannerMemory, PlannerParams, plan_step, plan_swarm, use_kernels
from tests.core.swarms import random_swarm


@pytest.fixture
def restore_backend() -> Iterator[None]:
    before = planner.kernels_backend()
    yield
    use_kernels(before)


def test_the_c_kernels_are_built() -> None:
    # setup.sh installs a C compiler, so a missing module here is a broken build, not a
    # machine without one (that machine runs the numpy code, which these tests also cover).
    if os.environ.get(planner.KERNELS_ENV) == "numpy":
        pytest.skip(f"{planner.KERNELS_ENV}=numpy asks for the numpy code")
    assert planner.kernels_backend() == "c", (
        "flight._kernels is not built: reinstall with a C compiler (pip install -e .)"
    )


def _both(fn):  # type: ignore[no-untyped-def]
    use_kernels("c")
    fast = fn()
    use_kernels("numpy")
    slow = fn()
    use_kernels("c")
    return fast, slow


@pytest.mark.parametrize("silhouette", ["bounding", "paper"])
@pytest.mark.parametrize("seed", range(40))
def test_c_and_numpy_plan_the_same_bits(seed: int, silhouette: str, restore_backend: None) -> None:
    states, ages, memories = random_swarm(seed, max_drones=40, crowded=seed % 2 == 1)
    cam = Camera.simulation()
    params = PlannerParams(silhouette=silhouette)  # type: ignore[arg-type]
    fast, slow = _both(lambda: plan_swarm(states, cam, params, memories, 2.0, ages))
    assert fast == slow


@pytest.mark.parametrize("silhouette", ["bounding", "paper"])
@pytest.mark.parametrize("seed", range(30))
def test_c_and_numpy_plan_the_same_bits_with_uncertain_positions(
    seed: int, silhouette: str, restore_backend: None
) -> None:
    # Every drone its own widened radius: the detour search takes one radius per drone.
    states, ages, memories = random_swarm(
        500 + seed, max_drones=40, crowded=seed % 2 == 1, uncertain=True
    )
    cam = Camera.simulation()
    params = PlannerParams(silhouette=silhouette)  # type: ignore[arg-type]
    fast, slow = _both(lambda: plan_swarm(states, cam, params, memories, 2.0, ages))
    assert fast == slow


@pytest.mark.parametrize("inward_mps", [0.0, 0.5])
@pytest.mark.parametrize("ring_m", [0.3, 0.45])
def test_a_drone_ringed_in_is_decided_the_same(
    inward_mps: float, ring_m: float, restore_backend: None
) -> None:
    # A ring of peers round one drone leaves it no free direction: it hovers while the ring
    # stands still and escapes when the ring closes in; both rules need every candidate's
    # worst clearance, the C search's slow path.
    ang = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    ring = [(ring_m * np.cos(a), 7.0, 3.0 + ring_m * np.sin(a)) for a in ang]
    states = [DroneState(1, 0, 0.0, (0.0, 7.0, 3.0), (0.0, 0.0, 0.0), (2.0, 7.0, 3.0), Mode.CRUISE)]
    for k, (p, a) in enumerate(zip(ring, ang, strict=True)):
        v = (-inward_mps * np.cos(a), 0.0, -inward_mps * np.sin(a))
        mode, dest = (Mode.CRUISE, (0.0, 7.0, 3.0)) if inward_mps else (Mode.HOLD, p)
        states.append(DroneState(k + 2, 0, 0.0, p, v, dest, mode))
    memories = [PlannerMemory()] * len(states)
    cam, params = Camera.simulation(), PlannerParams()
    fast, slow = _both(lambda: plan_swarm(states, cam, params, memories, 0.0))
    assert fast == slow
    expected = planner.Rule.ESCAPE if inward_mps else planner.Rule.NO_FREE_DIRECTION
    assert fast[0][0].reason.rule == expected


def test_more_pairs_than_the_first_guess_are_all_found(restore_backend: None) -> None:
    # One planning drone with 200 neighbours: more pairs than pair_scan's first buffers hold.
    rng = np.random.default_rng(3)
    n = 201
    pos = np.c_[rng.uniform(-3, 3, n), rng.uniform(6.5, 12.5, n), rng.uniform(2, 6, n)]
    states = [
        DroneState(k + 1, 0, 0.0, tuple(pos[k]), (0.3, 0.0, 0.0), (0.0, 9.0, 4.0), Mode.CRUISE)
        for k in range(n)
    ]
    own, peers = states[0], [Peer(s, 0.0) for s in states[1:]]
    cam, params = Camera(), PlannerParams()

    def step():  # type: ignore[no-untyped-def]
        swarm = planner._swarm_from(states, [0.0] * n)
        return plan_step(own, peers, cam, params, PlannerMemory(), 0.0), swarm

    (fast, _), (slow, _) = _both(step)
    assert fast == slow
    # and the scan itself, pair by pair
    rows = np.array([0])
    swarm = planner._swarm_from(states, [0.0] * n)
    t = planner._sample_times(params)
    k = t.size
    w, rho = planner._image(planner._predict(swarm.pos, swarm.vel, swarm.dest, t), 0.12, params)
    w_peer = np.concatenate([w, np.repeat(w[:, :1], k, 1)], axis=1)
    rho_peer = np.concatenate([rho, np.repeat(rho[:, :1], k, 1)], axis=1)
    reach = np.full(n, np.inf)  # every drone is a neighbour
    args = (rows, swarm, w_peer, rho_peer, reach, reach[:1], w_peer[:1], rho_peer[:1], 1e-3, k)
    fast_scan, slow_scan = _both(lambda: planner._scan_pairs(*args))
    assert fast_scan[0].size == n - 1 > 16 + 64
    for a, b in zip(fast_scan, slow_scan, strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)


finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(finite, st.floats(-1, 60), finite), min_size=1, max_size=30),
    st.floats(0.01, 2.0),
    st.sampled_from(["bounding", "paper"]),
)
def test_images_are_the_numpy_bits(
    points: list[tuple[float, float, float]], radius: float, silhouette: str
) -> None:
    p = np.array(points, dtype=np.float64)
    params = PlannerParams(silhouette=silhouette)  # type: ignore[arg-type]
    radii = np.linspace(radius, 2 * radius, p.shape[0])
    paths = np.stack([p, p[::-1], p * 0.5], axis=1)  # (M, 3 samples, 3): one radius per row
    before = planner.kernels_backend()
    try:
        for q, r in ((p, radius), (p, radii), (paths, radii[:, None]), (paths, radius)):
            fast, slow = _both(lambda: planner._image(q, r, params))  # noqa: B023
            assert np.array_equal(fast[0], slow[0], equal_nan=True)
            assert np.array_equal(fast[1], slow[1], equal_nan=True)
    finally:
        use_kernels(before)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(finite, finite, finite, finite, finite, finite, finite, finite, finite),
        min_size=1,
        max_size=20,
    ),
)
def test_predicted_paths_are_the_numpy_bits(rows: list[tuple[float, ...]]) -> None:
    a = np.array(rows, dtype=np.float64)
    pos, vel, dest = a[:, 0:3], a[:, 3:6], a[:, 6:9]
    vel[::3] = 0.0  # drones that stand still
    t = planner._sample_times(PlannerParams())
    before = planner.kernels_backend()
    try:
        fast, slow = _both(lambda: planner._predict(pos, vel, dest, t))
        assert np.array_equal(fast, slow, equal_nan=True)
    finally:
        use_kernels(before)


def test_the_kernels_refuse_buffers_of_the_wrong_size() -> None:
    _kernels = pytest.importorskip(
        "flight._kernels", reason="the C kernels are not built (test_the_c_kernels_are_built)"
    )

    with pytest.raises(ValueError, match="points: expected 6 items"):
        _kernels.images(2, 1, np.zeros(5), np.ones(1), False, np.empty(4), np.empty(2))
    with pytest.raises(ValueError, match="number of radii must divide"):
        _kernels.images(3, 2, np.zeros(9), np.ones(2), False, np.empty(6), np.empty(3))
    with pytest.raises(TypeError, match="out_rho: a C-contiguous writable buffer"):
        _kernels.images(1, 1, np.zeros(3), np.ones(1), False, np.empty(2), b"12345678")


def test_an_unknown_kernel_choice_is_refused_with_what_is_allowed() -> None:
    env = dict(os.environ, **{planner.KERNELS_ENV: "fortran"})
    out = subprocess.run(
        [sys.executable, "-c", "import flight.planner"],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode != 0
    assert "FLIGHT_PLANNER_KERNELS must be auto, c or numpy, got 'fortran'" in out.stderr


def test_the_numpy_code_can_be_asked_for() -> None:
    env = dict(os.environ, **{planner.KERNELS_ENV: "numpy"})
    out = subprocess.run(
        [sys.executable, "-c", "import flight.planner as p; print(p.kernels_backend())"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "numpy"
