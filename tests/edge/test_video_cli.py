"""``edge decode VIDEO`` on a file written with OpenCV, its bad inputs, and ``edge simulate``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge import PanelTransmitter, Renderer, RenderSettings
from edge.cli import main
from flight.camera import Camera
from led_tx import CellLayout, Keying, NrzModulator
from tests.edge.conftest import film_two_drones, sky_positions


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, set[bytes]]:
    """An MJPG .avi of two drones at 10 and 12 m sending OOK messages, 1920x1080 at 60 fps."""
    path = tmp_path_factory.mktemp("video") / "drones.avi"
    sent = film_two_drones(path)
    return path, sent


PILOT_OOK = ["--keying", "ook", "--modulation", "pilot"]  # what the conftest panels send


def test_decode_prints_each_tracks_messages(
    video: tuple[Path, set[bytes]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, sent = video
    out_json = tmp_path / "tracks.json"
    assert main(["decode", str(path), *PILOT_OOK, "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "1920x1080, 60 fps, codec MJPG, 200 frames" in text
    data = json.loads(out_json.read_text())
    got = {bytes.fromhex(m["payload_hex"]) for t in data["tracks"] for m in t["messages"]}
    assert len(data["tracks"]) == 2
    assert got == sent  # every message shown in full was received through the codec
    for payload in sent:
        assert payload.hex() in text
    assert data["refused"] == {} and data["frames"] == 200


def test_video_that_cannot_be_opened(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(tmp_path / "missing.avi")]) == 2
    assert "not found" in capsys.readouterr().err
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00\x01not a video" * 100)
    assert main(["decode", str(junk)]) == 2
    assert "cannot open video" in capsys.readouterr().err


def test_unknown_codec_is_named(
    video: tuple[Path, set[bytes]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "unknown_codec.avi"
    bad.write_bytes(video[0].read_bytes().replace(b"MJPG", b"QQZZ"))
    assert main(["decode", str(bad)]) == 2
    assert "its codec 'QQZZ' is not one this OpenCV build can decode" in capsys.readouterr().err


def test_frames_of_the_wrong_size(
    video: tuple[Path, set[bytes]], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["decode", str(video[0]), "--size", "1280x720"]) == 2
    err = capsys.readouterr().err
    assert "has 1920x1080 frames, the camera model expects 1280x720" in err


def test_decode_reads_the_nrz_modulation_through_the_codec(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The default modulation, on-off keyed: drones at 10 and 12 m (panels), their clocks off
    the camera's, filmed into an MJPG file and decoded. (Colour keying at 10 m loses frames
    to the codec's chroma subsampling, which smears colours across 4 px panels: counted as
    CRC failures and bad headers, see docs/edge.md.)"""
    poc = Camera.poc()
    path = tmp_path / "nrz.avi"
    distances = (10.0, 12.0)
    layouts = (CellLayout.PANELS, CellLayout.PANELS)
    txs = [
        PanelTransmitter(
            i + 1,
            NrzModulator(cell_layout=cl, keying=Keying.OOK),
            message_bytes=4,
            seed=i,
            start_s=-0.2,  # already sending when the camera starts
            clock_ppm=(150.0, -150.0)[i],
        )
        for i, cl in enumerate(layouts)
    ]
    r = Renderer(poc, settings=RenderSettings(seed=4))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (1920, 1080))
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    pos = sky_positions(distances)
    for k in range(240):
        writer.write(r.render(k, pos, txs).image)
    writer.release()
    out_json = tmp_path / "nrz.json"
    assert main(["decode", str(path), "--keying", "ook", "--json", str(out_json)]) == 0
    data = json.loads(out_json.read_text())
    got = {bytes.fromhex(m["payload_hex"]) for t in data["tracks"] for m in t["messages"]}
    # Every message begun after the tracks were confirmed and the timing locked on (0.5 s),
    # and ended half a second (the decoding delay) before the video did.
    sent = {
        m.payload
        for tx in txs
        for m in tx.sent_by(240 / 60 - 0.5)
        if m.first_symbol >= tx.symbol_index(0.5)
    }
    assert {p[0] for p in sent} == {1, 2}
    assert sent <= got <= {m.payload for tx in txs for m in tx.sent}


def test_corrupt_frames_in_a_file_do_not_crash(
    video: tuple[Path, set[bytes]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(video[0].read_bytes())
    rng = np.random.default_rng(0)
    # Scribble over a few JPEG frames in the middle of the file.
    for at in rng.integers(len(data) // 3, 2 * len(data) // 3, 6).tolist():
        data[at : at + 3000] = rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()
    bad = tmp_path / "corrupt.avi"
    bad.write_bytes(bytes(data))
    out_json = tmp_path / "c.json"
    assert main(["decode", str(bad), *PILOT_OOK, "--json", str(out_json)]) == 0
    result = json.loads(out_json.read_text())
    got = {bytes.fromhex(m["payload_hex"]) for t in result["tracks"] for m in t["messages"]}
    assert got <= video[1] and got  # what decodes is right; the scribbles cost the rest


def test_simulate_writes_the_metrics_and_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sim.json"
    plots = tmp_path / "plots"
    args = ["simulate", "--drones", "2", "--size", "640x360", "--hold", "0.5", "--max-time", "4"]
    assert main([*args, "--json", str(out), "--plots", str(plots)]) == 0
    data = json.loads(out.read_text())
    for key in ("detection_rate", "ber", "goodput_bps_per_drone", "frames", "drones", "policy"):
        assert key in data
    assert data["drones"] == 2 and data["policy"] == "paper"
    assert {r["policy"] for r in data["all"]} == {"paper", "straight"}
    assert data["per_distance"] and all("distance_m" in r for r in data["per_distance"])
    assert data["messages_received"] > 0
    assert sorted(p.name for p in plots.iterdir()) == ["goodput_vs_drones.png", "overlap_cost.png"]


def test_simulate_refuses_bad_counts(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["simulate", "--drones", "two"])
    assert "must be whole numbers separated by commas" in capsys.readouterr().err


def _write_log(path: Path, drone: int, x0: float, lines_before: list[str]) -> None:
    """A ``flight run --log`` file (docs/runner.md): ticks at 10 Hz, then the summary."""
    out = list(lines_before)
    out.append(
        json.dumps(
            {
                "t": 0.0,
                "mono": 99.9,
                "drone": drone,
                "phase": "takeoff",
                "own": {"seq": 0, "pos": [x0, 12.0, 1.0], "vel": [0, 0, 0]},
            }
        )
    )
    for k in range(40):
        t = 100.0 + k / 10
        out.append(
            json.dumps(
                {
                    "t": t,
                    "mono": t,
                    "drone": drone,
                    "phase": "fly" if k < 30 else "hold",
                    "mode": "CRUISE",
                    "own": {"seq": k, "pos": [x0 + 0.05 * k, 12.0, 1.8], "vel": [0.5, 0, 0]},
                    "peers": [],
                }
            )
        )
    out.append(json.dumps({"kind": "summary", "exit_code": 0, "arrived": True}))
    path.write_text("\n".join(out) + "\n", encoding="utf-8")


def test_simulate_replays_flight_run_logs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = tmp_path / "drone1.jsonl", tmp_path / "drone2.jsonl"
    _write_log(a, 1, -2.0, ["not json", '{"drone": 1, "phase": "fly", "own": {"pos": [1, 2]}}'])
    _write_log(b, 2, 1.0, [])
    out = tmp_path / "replay.json"
    assert main(["simulate", "--log", str(a), str(b), "--hold", "0.5", "--json", str(out)]) == 0
    assert "replaying drones [1, 2] over 3.9 s from 2 log(s); 2 malformed lines skipped" in (
        capsys.readouterr().out
    )
    data = json.loads(out.read_text())
    assert data["drones"] == 2 and data["policy"] == "flown (log replay)"
    # NRZ (the default): a drone's first message starts with the video, before its track is
    # confirmed and the receiver has the symbol timing; every later one arrives.
    assert data["modulation"] == "nrz"
    assert data["messages_sent"] - 2 <= data["messages_received"] <= data["messages_sent"]


def test_simulate_refuses_a_log_without_positions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "empty.jsonl"
    bad.write_text('garbage\n{"kind": "summary"}\n', encoding="utf-8")
    assert main(["simulate", "--log", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "no fly/hold ticks with a position" in err
    assert "(1 malformed lines skipped)" in err


def test_a_video_too_slow_for_the_symbol_rate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    slow = tmp_path / "slow.avi"
    writer = cv2.VideoWriter(str(slow), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (320, 180))
    for k in range(5):
        writer.write(np.full((180, 320, 3), 40 * k, dtype=np.uint8))
    writer.release()
    assert main(["decode", str(slow)]) == 2
    assert "runs at 25 fps: it must sample each of the 30 symbols/s at least twice" in (
        capsys.readouterr().err
    )
