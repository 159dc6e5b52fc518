"""Scenario files (TOML) and destinations: loaded exactly, or refused naming what is wrong."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flight.camera import Camera
from flight.planner import PlannerParams
from flight.scenario import (
    Scenario,
    ScenarioError,
    check_destination,
    load_scenario,
    random_drones,
    scenario_from_dict,
)

REPO = Path(__file__).resolve().parents[2]

FULL = """
[camera]
preset = "simulation"
hfov_deg = 100.0
height_m = 1.5
[camera.detectable]
r_min_m = 3.0
r_max_m = 30.0
[camera.geodetic]
lat_deg = 35.68
lon_deg = 139.76
alt_amsl_m = 40.0
heading_deg = 90.0

[area]
x_m = [-2.0, 2.0]
y_m = [7.0, 11.0]
height_m = [3.5, 6.0]

[planner]
speed_mps = 0.8
wait_timeout_s = 2.0
margin_px = 4.0

[sim]
dt_s = 0.02
drones = 5
position_noise_m = 0.05

[[drones]]
id = 1
start = [-2.0, 8.0, 3.0]
destination = [2.0, 9.0, 4.0]

[[drones]]
id = 4
start = [1.0, 10.0, 3.0]
destination = [-1.0, 8.0, 2.5]
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _refused(tmp_path: Path, text: str) -> str:
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, text))
    return str(err.value)


def test_a_full_scenario_file_is_loaded_as_written(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, FULL))
    assert sc.camera.intrinsics.hfov_deg == pytest.approx(100.0)
    assert sc.camera.pose.height_m == 1.5
    assert (sc.camera.detectable.r_min_m, sc.camera.detectable.r_max_m) == (3.0, 30.0)
    assert sc.geodetic.lat_deg == 35.68 and sc.geodetic.heading_deg == 90.0
    assert sc.area.x_m == (-2.0, 2.0) and sc.area.y_m == (7.0, 11.0)
    assert sc.area.height_m == (3.5, 6.0)
    assert sc.planner.speed_mps == 0.8 and sc.planner.wait_timeout_s == 2.0
    assert sc.planner.margin_px == 4.0
    assert sc.planner.drone_radius_m == PlannerParams().drone_radius_m  # unset: the default
    assert sc.sim.dt_s == 0.02 and sc.sim.drones == 5 and sc.sim.position_noise_m == 0.05
    assert [(d.drone_id, d.start, d.destination) for d in sc.drones] == [
        (1, (-2.0, 8.0, 3.0), (2.0, 9.0, 4.0)),
        (4, (1.0, 10.0, 3.0), (-1.0, 8.0, 2.5)),
    ]


def test_an_empty_file_is_the_default_scenario(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, ""))
    default = Scenario()
    assert sc.camera == default.camera and sc.area == default.area
    assert sc.planner == default.planner and sc.sim == default.sim and sc.drones == ()


def test_the_defaults_are_the_papers_simulation() -> None:
    sc = Scenario()
    assert sc.sim.drones == 8 and sc.planner.drone_radius_m == 0.12
    assert sc.planner.speed_mps == 1.0
    assert sc.area.x_m[1] - sc.area.x_m[0] == 6.0 and sc.area.y_m[1] - sc.area.y_m[0] == 6.0
    assert sc.area.height_m == (3.0, 7.0)


def test_the_shipped_scenario_files_load() -> None:
    paper = load_scenario(REPO / "scenarios" / "paper.toml")
    assert paper.camera == Camera.simulation() and paper.area == Scenario().area
    poc = load_scenario(REPO / "scenarios" / "poc.toml")
    assert poc.camera.name == "poc" and poc.camera.detectable.r_min_m == 10.0


def test_the_poc_preset_from_a_file(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, '[camera]\npreset = "poc"\n[area]\ny_m = [18.0, 24.0]\n'))
    assert sc.camera == Camera.poc()


def test_random_drones_lie_in_the_area_and_are_detectable() -> None:
    sc = Scenario()
    drones = random_drones(sc, 8, np.random.default_rng(3))
    assert [d.drone_id for d in drones] == list(range(1, 9))
    for d in drones:
        for p in (d.start, d.destination):
            assert sc.area.x_m[0] <= p[0] <= sc.area.x_m[1]
            assert sc.area.y_m[0] <= p[1] <= sc.area.y_m[1]
            height = p[2] + sc.camera.pose.height_m
            assert sc.area.height_m[0] <= height <= sc.area.height_m[1]
            assert sc.camera.check(p, 0.12)


# -- unknown keys -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "key", "where"),
    [
        ("colour = 1\n", "'colour'", "scenario.toml"),
        ("[planner]\nspeed = 2.0\n", "'speed'", "[planner]"),
        ("[camera]\nfov = 90\n", "'fov'", "[camera]"),
        ("[camera.detectable]\nr_max = 50\n", "'r_max'", "[camera.detectable]"),
        ("[camera.geodetic]\nlat = 1\n", "'lat'", "[camera.geodetic]"),
        ("[area]\nz_m = [1, 2]\n", "'z_m'", "[area]"),
        ("[sim]\nsteps = 10\n", "'steps'", "[sim]"),
        (
            "[[drones]]\nid = 1\nstart = [0, 8, 3]\ndestination = [1, 8, 3]\nspeed = 2\n",
            "'speed'",
            "drones[0]",
        ),
    ],
)
def test_an_unknown_key_is_refused_with_its_name(
    tmp_path: Path, text: str, key: str, where: str
) -> None:
    msg = _refused(tmp_path, text)
    assert f"unknown key {key}" in msg and where in msg
    assert "allowed:" in msg


# -- contradictory or out-of-range parameters ---------------------------------------------------


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[camera]\nhfov_deg = 90.0\nfx_px = 1000.0\n", "give hfov_deg or fx_px, not both"),
        (
            "[camera.detectable]\nr_max_m = 50.0\n[camera.detectable.lens]\nfocal_m = 0.025\n"
            "magnification = 1.0\nhalf_width_m = 0.01\n",
            "give one form",
        ),
        ("[camera.detectable]\nr_min_m = 50.0\n", "0 <= r_min < r_max, got [50.0, 40.0]"),
        ("[area]\nx_m = [3.0, -3.0]\n", "area.x_m must be [low, high] with low < high"),
        ("[area]\ny_m = [-4.0, 2.0]\n", "area.y_m must lie in front of the camera"),
        (
            "[planner]\ncontrol_period_s = 2.0\n",
            "control_period_s (2.0 s) must not exceed horizon_s",
        ),
        (
            "[planner]\nwait_timeout_s = 0.0\n",
            "wait_timeout_s must be a finite number > 0, got 0.0",
        ),
        ("[sim]\ngnss_bias_h_m = -1.0\n", "sim.gnss_bias_h_m must be a finite number >= 0 (m)"),
        ("[sim]\ngnss_tau_s = 0.0\n", "sim.gnss_tau_s must be a finite number > 0 (s), got 0.0"),
        ('[sim]\ngnss_noise_v_m = "x"\n', "sim.gnss_noise_v_m must be a number, got 'x'"),
        ("[sim]\ngnss_smoothing_s = 40.0\n", "sim.gnss_smoothing_s (40.0 s) must be at most half"),
        ("[sim]\ncamera_feedback = 1\n", "sim.camera_feedback must be true or false, got 1"),
        ("[sim]\ncamera_miss_rate = 1.0\n", "sim.camera_miss_rate must be in [0, 0.99]"),
        ("[sim]\ncamera_sigma_px = 0.0\n", "sim.camera_sigma_px must be in (0, 1000] pixels"),
        ("[sim]\ncamera_max_age_s = -1.0\n", "sim.camera_max_age_s must be > 0 s, got -1.0"),
        ("[sim]\ncamera_frames = 0\n", "sim.camera_frames must be a whole number from 1 to 100"),
        ("[sim]\ncamera_frames = 2.5\n", "sim.camera_frames must be a whole number from 1 to 100"),
        (
            "[planner]\nuncertainty_sigmas = -1.0\n",
            "uncertainty_sigmas must be a finite number >= 0, got -1.0",
        ),
        (
            "[planner]\ndrone_radius_m = -0.1\n",
            "drone_radius_m must be a finite number > 0, got -0.1",
        ),
        ('[planner]\nspeed_mps = "fast"\n', "speed_mps must be a finite number > 0, got 'fast'"),
        ("[sim]\ndrones = 2.5\n", "sim.drones must be a whole number in [1, 4096], got 2.5"),
        ("[sim]\ndt_s = 0.0\n", "sim.dt_s must be in (0, 1] s, got 0.0"),
        ('[camera]\npreset = "gopro"\n', "camera.preset must be one of ['poc', 'simulation']"),
        ("[camera]\nhfov_deg = 200.0\n", "hfov_deg must be in (0, 180) degrees, got 200.0"),
        (
            "[camera.geodetic]\nlat_deg = 100.0\nlon_deg = 0.0\nalt_amsl_m = 0.0\n",
            "camera latitude must be in [-90, 90] degrees, got 100.0",
        ),
        ("[camera.geodetic]\nlat_deg = 10.0\n", "[camera.geodetic] lacks alt_amsl_m, lon_deg"),
        (
            "[[drones]]\nid = 1\nstart = [0.0, 8.0, 3.0]\ndestination = [1.0, 8.0, 3.0]\n"
            "[[drones]]\nid = 1\nstart = [1.0, 9.0, 3.0]\ndestination = [2.0, 9.0, 3.0]\n",
            "drone ids must be unique, got [1, 1]",
        ),
        ("[[drones]]\nid = 1\nstart = [0.0, 8.0, 3.0]\n", "drones[0] lacks destination"),
        (
            "[[drones]]\nid = 0\nstart = [0.0, 8.0, 3.0]\ndestination = [1.0, 8.0, 3.0]\n",
            "drones[0].id must be a whole number from 1 to 255",
        ),
        # Issue 10, finding 6: the wire allows 255 at most.
        (
            "[[drones]]\nid = 300\nstart = [0.0, 8.0, 3.0]\ndestination = [1.0, 8.0, 3.0]\n",
            "drones[0].id must be a whole number from 1 to 255 (a MAVLink system id, as on the "
            "wire), got 300",
        ),
        # Issue 10, finding 6: safety parameters have bounds; a bool is not a number.
        (
            "[planner]\nstale_after_s = 1e300\n",
            "stale_after_s = 1e+300 is out of range; allowed: [0.001, 5]",
        ),
        ("[planner]\nhorizon_samples = true\n", "horizon_samples must be a whole number"),
        ("[planner]\nmargin_px = 1e9\n", "margin_px = 1000000000.0 is out of range"),
        (
            "[[drones]]\nid = 1\nstart = [0.0, 8.0]\ndestination = [1.0, 8.0, 3.0]\n",
            "drones[0].start must be [x, y, z] in metres, got [0.0, 8.0]",
        ),
        ("drones = 3\n", "drones must be an array of tables"),
        ("[camera\n", "is not valid TOML"),
    ],
)
def test_bad_or_contradictory_parameters_are_refused(tmp_path: Path, text: str, words: str) -> None:
    assert words in _refused(tmp_path, text)


def test_the_gnss_and_camera_keys_are_read(tmp_path: Path) -> None:
    sc = load_scenario(
        _write(
            tmp_path,
            "[sim]\ngnss_bias_h_m = 1.0\ngnss_tau_s = 30.0\n"
            "share_uncertainty = true\ncamera_feedback = true\n"
            "camera_latency_s = 0.2\n",
        )
    )
    model = sc.sim.gnss()
    assert (model.bias_sigma_h_m, model.bias_sigma_v_m, model.bias_tau_s) == (1.0, 0.5, 30.0)
    assert sc.sim.share_uncertainty and sc.sim.camera_feedback and sc.sim.camera_latency_s == 0.2


def test_a_value_of_the_wrong_type_names_its_key(tmp_path: Path) -> None:
    assert "dt_s" in _refused(tmp_path, '[sim]\ndt_s = "fast"\n')


def test_a_missing_file_is_refused_with_its_path(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError, match="cannot read scenario file .*nowhere.toml"):
        load_scenario(missing)


# -- destinations and starts checked before anything moves -------------------------------------


def _drone(start: str, destination: str) -> str:
    return f"[[drones]]\nid = 3\nstart = {start}\ndestination = {destination}\n"


def test_a_destination_behind_the_camera_is_refused_with_the_value(tmp_path: Path) -> None:
    msg = _refused(tmp_path, _drone("[0.0, 8.0, 3.0]", "[0.0, -5.0, 3.0]"))
    assert "drone 3 destination (0, -5, 3) is behind the camera: y = -5 m, must be > 0" in msg


def test_a_destination_outside_the_range_gives_the_distance_and_the_band(tmp_path: Path) -> None:
    msg = _refused(tmp_path, _drone("[0.0, 8.0, 3.0]", "[0.0, 45.0, 3.0]"))
    assert "drone 3 destination (0, 45, 3) is 45.10 m from the camera" in msg
    assert "outside the detectable range [2, 40] m" in msg


def test_a_start_outside_the_field_of_view_is_refused(tmp_path: Path) -> None:
    msg = _refused(tmp_path, _drone("[30.0, 8.0, 3.0]", "[0.0, 8.0, 3.0]"))
    assert "drone 3 start (30, 8, 3)" in msg and "outside the field of view" in msg


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_a_non_finite_coordinate_is_refused(tmp_path: Path, bad: str) -> None:
    msg = _refused(tmp_path, _drone("[0.0, 8.0, 3.0]", f"[0.0, {bad}, 3.0]"))
    assert "drones[0].destination must be a finite number" in msg and bad.lstrip("-") in msg


def test_the_users_example_destination_is_valid_with_the_defaults() -> None:
    assert check_destination(Camera.simulation(), PlannerParams(), "3,5,4") == (3.0, 5.0, 4.0)


def test_the_users_example_destination_is_invalid_under_the_poc_preset() -> None:
    with pytest.raises(ScenarioError) as err:
        check_destination(Camera.poc(), PlannerParams(), "3,5,4")
    msg = str(err.value)
    assert "destination (3, 5, 4) is 7.07 m from the camera" in msg
    assert "outside the detectable range [10, 80] m" in msg


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("3,5", "must be three numbers x,y,z"),
        ("3;5;4", "must be three numbers x,y,z"),
        ("a,b,c", "must be three numbers x,y,z"),
        ("0,-5,4", "behind the camera: y = -5 m, must be > 0"),
        ("nan,5,4", "not finite"),
        ("0,5,inf", "not finite"),
        ("0,60,4", "outside the detectable range [2, 40] m"),
    ],
)
def test_bad_destinations_are_refused_with_the_value(text: str, words: str) -> None:
    with pytest.raises(ScenarioError) as err:
        check_destination(Camera.simulation(), PlannerParams(), text)
    assert words in str(err.value)


def test_scenario_from_dict_refuses_a_non_table() -> None:
    with pytest.raises(ScenarioError, match="must be a table"):
        scenario_from_dict({"planner": 3})


def test_validation_happens_before_anything_moves() -> None:
    """A Scenario built in code is checked by validate() with the same messages."""
    from flight.scenario import DroneSpec

    sc = Scenario(drones=(DroneSpec(1, (0.0, 8.0, 3.0), (0.0, 8.0, math.inf)),))
    with pytest.raises(ScenarioError, match="drone 1 destination .* not finite"):
        sc.validate()
