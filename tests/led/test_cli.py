"""``led-tx`` argument handling (the commands themselves run against the emulator in
tests/led/test_firmware_emulated.py)."""

from __future__ import annotations

import numpy as np
import pytest

from led_tx import PanelLayout
from led_tx.cli import main, pattern_frames


def test_bad_arguments_exit_2_and_say_why(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["send", "/nonexistent/file", "--port", "/dev/null", "--repeat", "0"]) == 2
    assert "--repeat 0 must be at least 1" in capsys.readouterr().err
    assert main(["send", "/nonexistent/file", "--port", "/dev/null", "--rate", "0"]) == 2
    assert "--rate 0.0 must be > 0" in capsys.readouterr().err


def test_a_bad_modulation_is_refused_with_the_allowed_values(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["send", "/nonexistent/file", "--port", "/dev/null", "--modulation", "manchester"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--modulation: invalid choice: 'manchester'" in err
    assert "'nrz'" in err and "'pilot'" in err


def test_send_defaults_to_the_modulation_edge_decode_defaults_to() -> None:
    from edge.cli import build_parser
    from led_tx import DEFAULT_MODULATION
    from led_tx.cli import _parser

    send = _parser().parse_args(["send", "FILE"])
    decode = build_parser().parse_args(["decode", "VIDEO"])
    assert send.modulation == decode.modulation == DEFAULT_MODULATION.value == "nrz"


def test_a_port_that_does_not_exist_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stats", "--port", "/nonexistent/ttyACM9"]) == 1
    assert "cannot open serial port '/nonexistent/ttyACM9'" in capsys.readouterr().err


def test_patterns() -> None:
    layout = PanelLayout()
    off = next(pattern_frames("off"))
    assert off.shape == (144, 3) and not off.any()
    red = next(pattern_frames("red"))
    assert (red[:, 0] > 0).all() and not red[:, 1:].any()
    grid = pattern_frames("grid")
    a, b = layout.from_chain(next(grid)), layout.from_chain(next(grid))
    assert a[0, 0, 0] > 0 and a[0, 1, 0] == 0 and np.array_equal(a[:, ::-1], b)
    chase = pattern_frames("chase")
    lit = [
        int(np.flatnonzero(layout.from_chain(next(chase))[..., 0].reshape(-1))[0]) for _ in range(3)
    ]
    assert lit == [0, 1, 2]
