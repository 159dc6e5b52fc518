"""``flight run``'s options: everything is checked before anything connects, and the runner
flies with at least the margins a wandering, noisy vehicle needs."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from flight import cli
from flight._run_cli import build_runner_config, parse_camera
from flight.errors import UsageError
from flight.planner import PlannerParams
from flight.runner import FLIGHT_MARGINS, RunnerConfig, flight_params


def args(*argv: str) -> argparse.Namespace:
    return cli.build_parser().parse_args(["run", *argv])


def test_the_users_example_is_a_valid_flight_with_the_defaults() -> None:
    config, broker, url = build_runner_config(args("--drone-id", "1", "--dest", "3,5,4"))
    assert config.destination == (3.0, 5.0, 4.0)
    # No --camera, no scenario pose: not a silent default somewhere on Earth (issue 10, finding
    # 6), but the pose the swarm shares on the broker (the runner refuses if there is none).
    assert config.pose is None
    assert config.link_loss == "land" and config.link_loss_after_s == 15.0
    assert config.rate_hz == 20.0 and config.on_arrival == "hold"
    assert url == "udpin://0.0.0.0:14540"
    assert broker.url == "mqtt://127.0.0.1:1883"
    assert config.params.control_period_s == pytest.approx(0.05)


def test_drone_n_listens_where_px4_instance_n_minus_1_sends() -> None:
    assert build_runner_config(args("--drone-id", "3", "--dest", "3,5,4"))[2] == (
        "udpin://0.0.0.0:14542"
    )
    assert build_runner_config(args("--drone-id", "12", "--dest", "3,5,4"))[2] == (
        "udpout://127.0.0.1:14591"
    )


@pytest.mark.parametrize(
    ("dest", "says"),
    [
        ("3,5", "three numbers"),
        ("3,five,4", "three numbers"),
        ("nan,5,4", "nan"),
        ("0,-5,4", "behind the camera"),
        ("3,60,4", "outside the detectable range"),
    ],
)
def test_a_bad_destination_is_refused_naming_the_value(dest: str, says: str) -> None:
    with pytest.raises(UsageError, match=says) as info:
        build_runner_config(args("--drone-id", "1", f"--dest={dest}"))
    assert dest.split(",")[0] in str(info.value)


def test_flight_margins_are_a_floor_over_the_scenarios_planner() -> None:
    params = flight_params(PlannerParams(), 20.0)
    for name, floor in FLIGHT_MARGINS.items():
        assert getattr(params, name) == floor
    wider = flight_params(PlannerParams(position_uncertainty_m=0.5, margin_px=9.0), 40.0, 2.0)
    assert wider.position_uncertainty_m == 0.5 and wider.margin_px == 9.0
    assert wider.control_period_s == pytest.approx(0.025) and wider.speed_mps == 2.0


def test_camera_pose_parsing() -> None:
    pose = parse_camera("47.4,8.5,489,30,10")
    assert (pose.lat_deg, pose.heading_deg, pose.pitch_deg) == (47.4, 30.0, 10.0)
    with pytest.raises(UsageError, match="LAT,LON,ALT,HEADING"):
        parse_camera("47.4,8.5,489")
    with pytest.raises(UsageError, match="latitude"):
        parse_camera("147.4,8.5,489,0")


def test_a_pitched_camera_pose_tilts_the_camera_model_too() -> None:
    config, _, _ = build_runner_config(
        args("--drone-id", "1", "--dest", "0,8,2", "--camera", "47.4,8.5,489,0,10")
    )
    assert config.camera.pose.pitch_deg == 10.0 and config.pose.pitch_deg == 10.0


def test_the_destination_may_come_from_the_scenario(tmp_path: Path) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text("[[drones]]\nid = 2\nstart = [0.0, 8.0, 3.0]\ndestination = [1.0, 9.0, 3.0]\n")
    config, _, _ = build_runner_config(args("--drone-id", "2", "--scenario", str(toml)))
    assert config.destination == (1.0, 9.0, 3.0)
    with pytest.raises(UsageError, match="no destination"):
        build_runner_config(args("--drone-id", "3", "--scenario", str(toml)))


def test_bad_broker_options_are_refused_before_connecting(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="scheme"):
        build_runner_config(args("--drone-id", "1", "--dest", "3,5,4", "--broker", "http://x"))
    with pytest.raises(UsageError, match="password"):
        build_runner_config(args("--drone-id", "1", "--dest", "3,5,4", "--broker",
                                 "mqtt://u:secret@host:1883"))  # fmt: skip


def test_runner_config_refuses_rates_px4_would_not_accept() -> None:
    base = build_runner_config(args("--drone-id", "1", "--dest", "3,5,4"))[0]
    for rate in (2.0, 0.5, float("nan"), 500.0):
        with pytest.raises(ValueError, match="rate"):
            RunnerConfig(**{**base.__dict__, "rate_hz": rate}).validate()


def test_cli_exit_code_2_and_message_for_a_refused_destination(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli.main(["run", "--drone-id", "1", "--dest", "0,-5,4"]) == 2
    err = capsys.readouterr().err
    assert "refused" in err and "behind the camera" in err and "-5" in err


def test_the_led_modulation_defaults_to_what_edge_decode_expects() -> None:
    from edge.cli import build_parser
    from flight._led import LedBeacon

    config = build_runner_config(args("--drone-id", "1", "--dest", "3,5,4", "--led-port", "P"))[0]
    assert config.led_modulation is None  # led_tx's default
    beacon = LedBeacon("P", "telemetry", config.camera, lambda: None)
    decode = build_parser().parse_args(["decode", "VIDEO"])
    assert beacon.modulation.value == decode.modulation == "nrz"
    assert beacon.stats.as_dict()["modulation"] == "nrz"
    pilot = build_runner_config(
        args("--drone-id", "1", "--dest", "3,5,4", "--led-port", "P", "--led-modulation", "pilot")
    )[0]
    assert pilot.led_modulation == "pilot"
    assert (
        LedBeacon("P", "telemetry", config.camera, lambda: None, modulation="pilot").modulation
        == "pilot"
    )


def test_the_led_modulation_is_refused_without_led_port_or_when_unknown(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(UsageError, match="--led-modulation needs --led-port"):
        build_runner_config(args("--drone-id", "1", "--dest", "3,5,4", "--led-modulation", "nrz"))
    assert cli.main(["run", "--drone-id", "1", "--dest", "3,5,4", "--led-modulation", "nrz"]) == 2
    assert "--led-modulation needs --led-port" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        args("--drone-id", "1", "--dest", "3,5,4", "--led-port", "P", "--led-modulation", "ppm")
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'ppm'" in err and "'nrz'" in err and "'pilot'" in err
    base = build_runner_config(args("--drone-id", "1", "--dest", "3,5,4", "--led-port", "P"))[0]
    with pytest.raises(ValueError, match="LED modulation 'ppm' is not one of") as info:
        RunnerConfig(**{**base.__dict__, "led_modulation": "ppm"}).validate()
    assert "nrz" in str(info.value) and "pilot" in str(info.value)


def test_the_runner_loop_is_uvloop_where_installed_unless_turned_off(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import asyncio
    import importlib.util

    from flight import _run_cli

    async def on_uvloop() -> int:
        return int(type(asyncio.get_running_loop()).__module__.startswith("uvloop"))

    monkeypatch.setenv("FLIGHT_EVENT_LOOP", "asyncio")
    assert _run_cli.event_loop_name() == "asyncio"
    assert _run_cli.run_event_loop(on_uvloop()) == 0
    monkeypatch.delenv("FLIGHT_EVENT_LOOP")
    installed = importlib.util.find_spec("uvloop") is not None
    assert _run_cli.event_loop_name() == ("uvloop" if installed else "asyncio")
    assert _run_cli.run_event_loop(on_uvloop()) == int(installed)


def test_a_misspelt_event_loop_choice_is_refused_before_anything_connects(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("FLIGHT_EVENT_LOOP", "asycnio")
    assert cli.main(["run", "--drone-id", "1", "--dest", "3,5,4"]) == 2
    err = capsys.readouterr().err
    assert "FLIGHT_EVENT_LOOP must be auto, uvloop or asyncio, got 'asycnio'" in err


def test_an_injected_gnss_error_is_off_by_default_and_refused_when_malformed() -> None:
    config, _, _ = build_runner_config(args("--drone-id", "1", "--dest", "3,5,4"))
    assert config.injected_gnss_error is None  # never on a real flight unless asked
    config, _, _ = build_runner_config(
        args("--drone-id", "1", "--dest", "3,5,4", "--inject-gnss-error", "1.0,0.4")
    )
    injected = config.injected_gnss_error
    assert injected is not None
    assert (injected.bias_sigma_h_m, injected.bias_sigma_v_m) == (1.0, 0.4)
    for bad in ("-1", "1,2,3", "nan", "metre"):
        with pytest.raises(UsageError, match=r"--inject-gnss-error .* \(0, 100\]"):
            build_runner_config(
                args("--drone-id", "1", "--dest", "3,5,4", "--inject-gnss-error", bad)
            )
