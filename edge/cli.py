"""``edge``: decode a video of drones, or measure what the positioning is worth in data.

``edge decode VIDEO`` reads a video file with OpenCV and prints, per drone track, the
messages received (good CRC) and the decoder's statistics. ``edge simulate`` flies a scenario
with the positioning policy and the straight baseline (``flight.sim``) or replays ``flight
run --log`` files, films it with the synthetic camera and receives it: ``--json`` writes the
metrics, ``--plots`` the figures. ``edge serve --source SRC --broker URL`` is the live edge
server (a file, a camera or a network stream in real time; measurements, link reports and
messages over MQTT). Exit codes: 0 done, 2 bad input (the message says why), 3 no broker.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from edge._pipeline import Receiver
from edge._serve import SourceError
from edge._simulate import (
    ReplayError,
    positions_from_logs,
    receive_trajectories,
    replay_frames,
    simulate,
    summarise,
)
from edge._video import VideoError, VideoSource
from flight.camera import Camera
from flight.scenario import Scenario, ScenarioError, load_scenario
from flight.sim import POLICIES, Policy
from led_tx import DEFAULT_KEYING, DEFAULT_MODULATION, Keying, Modulation


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"size {text!r} must be WIDTHxHEIGHT in pixels, e.g. 1920x1080"
        ) from None
    if w < 32 or h < 32:
        raise argparse.ArgumentTypeError(f"size {text!r} must be at least 32x32 pixels")
    return w, h


def _counts(text: str) -> list[int]:
    try:
        counts = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"drone counts {text!r} must be whole numbers separated by commas, e.g. 2,4,8"
        ) from None
    if not counts or any(c < 1 or c > 32 for c in counts):
        raise argparse.ArgumentTypeError(f"drone counts {text!r} must each be in 1..32")
    return counts


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="edge",
        description="Decode a video of drones, or measure what the positioning is worth in data.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("decode", help="decode the drones' LED panels in a video file")
    d.add_argument("video", type=Path)
    d.add_argument(
        "--keying",
        choices=[k.value for k in Keying],
        default=DEFAULT_KEYING.value,
        help=f"the panels' keying (default {DEFAULT_KEYING.value}, what led-tx send and "
        "flight run --led-port send)",
    )
    d.add_argument(
        "--modulation",
        choices=[m.value for m in Modulation],
        default=DEFAULT_MODULATION.value,
        help="the panels' modulation: nrz (default) or pilot (issue 4's, pilots and counter)",
    )
    d.add_argument(
        "--size",
        type=_size,
        default=None,
        help="frame size the camera model expects (refuse others); default: the video's",
    )
    d.add_argument("--max-frames", type=int, default=None)
    d.add_argument(
        "--symbol-rate", type=float, default=30.0, help="the panels' symbols per second (30)"
    )
    d.add_argument("--json", type=Path, dest="json_path", help="write the tracks as JSON here")
    s = sub.add_parser("simulate", help="film a simulated run and measure the data received")
    s.add_argument("--scenario", type=Path, default=None, help="scenario TOML (default: PoC)")
    s.add_argument("--drones", type=_counts, default=[2, 4, 8], help="drone counts, e.g. 2,4,8")
    s.add_argument("--policy", choices=[*POLICIES, "both"], default="both")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--runs", type=int, default=1, help="seeds per drone count and policy")
    s.add_argument("--keying", choices=[k.value for k in Keying], default=Keying.COLOUR.value)
    s.add_argument(
        "--modulation",
        choices=[m.value for m in Modulation],
        default=DEFAULT_MODULATION.value,
        help="the panels' modulation: nrz (default) or pilot (issue 4's, pilots and counter)",
    )
    s.add_argument("--message-bytes", type=int, default=8, help="payload per message (8)")
    s.add_argument("--size", type=_size, default=None, help="render at WxH (default: camera's)")
    s.add_argument("--hold", type=float, default=2.0, help="seconds filmed after the run ends")
    s.add_argument("--max-time", type=float, default=None, help="end each flight after S s")
    s.add_argument(
        "--log", type=Path, nargs="+", default=None, help="replay flight run --log files instead"
    )
    s.add_argument("--json", type=Path, dest="json_path")
    s.add_argument("--plots", type=Path, default=None, help="write the figures into this folder")
    v = sub.add_parser("serve", help="the live edge server: a video, camera or stream to MQTT")
    v.add_argument(
        "--source",
        required=True,
        help="a video file, a camera (/dev/videoN or N) or a stream (udp://HOST:PORT, rtsp://...)",
    )
    v.add_argument(
        "--camera",
        default="poc",
        help="the camera model: 'poc' (default) or a scenario TOML whose [camera] it is; "
        "scaled to the source's frame size",
    )
    v.add_argument("--camera-id", default="cam0", help="the camera's name on the wire (cam0)")
    v.add_argument("--broker", default=None, help="mqtt://HOST:PORT (none: files only)")
    v.add_argument("--topic-prefix", default=None, help="topic prefix (default vlc/default)")
    v.add_argument(
        "--keying",
        choices=[k.value for k in Keying],
        default=DEFAULT_KEYING.value,
        help=f"the panels' keying (default {DEFAULT_KEYING.value}, flight run --led-port's)",
    )
    v.add_argument(
        "--modulation",
        choices=[m.value for m in Modulation],
        default=DEFAULT_MODULATION.value,
        help="the panels' modulation (default nrz)",
    )
    v.add_argument(
        "--fps",
        type=float,
        default=None,
        help="the source's frame rate (default: what it says; a file is read at this rate)",
    )
    v.add_argument("--symbol-rate", type=float, default=30.0, help="symbols per second (30)")
    v.add_argument("--buffer", type=int, default=2, help="frames waiting at most (2)")
    v.add_argument(
        "--opencv-threads",
        type=int,
        default=1,
        help="OpenCV's worker threads for the server thread's work (1: none beside it; "
        "its regions are small, and the grabber and the search use the other core)",
    )
    v.add_argument(
        "--full-detect-every",
        type=int,
        default=6,
        help="frames between whole-frame searches (6; 1: every frame)",
    )
    v.add_argument(
        "--search",
        choices=["background", "inline"],
        default="background",
        help="the whole-frame search in a worker process off the frame path (default), or on it",
    )
    v.add_argument(
        "--frames",
        choices=["auto", "bgr"],
        default="auto",
        help="auto (default): a stream of raw I420 frames is kept as it comes and converted to "
        "BGR only where it is read; bgr: every frame converted whole by the reader (as before)",
    )
    v.add_argument(
        "--confirm-messages",
        type=int,
        default=2,
        help="telemetry messages naming a drone that identify a track no shared state is "
        "near (2; one with a shared state near it)",
    )
    v.add_argument("--messages", type=Path, default=None, help="append decoded messages here")
    v.add_argument("--record", type=Path, default=None, help="append measurements here (JSONL)")
    v.add_argument("--max-frames", type=int, default=None)
    v.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    v.add_argument("--open-timeout", type=float, default=10.0, help="seconds to open SRC (10)")
    v.add_argument("--read-timeout", type=float, default=5.0, help="seconds one frame may take (5)")
    v.add_argument(
        "--stall",
        type=float,
        default=10.0,
        help="a camera or stream ends after S seconds without a frame (10)",
    )
    v.add_argument("--json", type=Path, dest="json_path", help="write a summary here")
    v.add_argument("--quiet", action="store_true", help="no status line")
    return parser


def cmd_decode(args: argparse.Namespace) -> int:
    source = VideoSource(args.video, expected_size=args.size)
    fps = source.fps if source.fps > 0 else 60.0
    if not args.symbol_rate > 0 or fps < 2 * args.symbol_rate:
        source.close()
        raise VideoError(
            f"video {str(args.video)!r} runs at {fps:g} fps: it must sample each of the "
            f"{args.symbol_rate:g} symbols/s at least twice, so at least "
            f"{2 * args.symbol_rate:g} fps (the paper's camera films at 60)"
        )
    rx = Receiver(
        frame_size=source.size,
        keying=Keying(args.keying),
        samples_per_symbol=fps / args.symbol_rate,
        modulation=Modulation(args.modulation),
    )
    print(
        f"{args.video}: {source.size[0]}x{source.size[1]}, {source.fps:g} fps, codec "
        f"{source.fourcc}, {source.frame_count} frames"
    )
    for index, frame in source.frames():
        if args.max_frames is not None and index >= args.max_frames:
            break
        rx.process(frame, index)
    reports = rx.reports()
    for rep in reports:
        st = rep.demod
        print(
            f"track {rep.track_id}: frames {rep.first_frame}..{rep.last_frame}, "
            f"{len(rep.messages)} messages ({rep.good_bits} bits), symbols {st.symbols}, "
            f"CRC failures {st.crc_failures}, bad headers {st.bad_headers}, frames lost "
            f"{st.frames_lost}, missed symbols {st.missed_symbols}, torn {st.torn_samples}"
        )
        for frame_no, payload in rep.messages:
            print(f"  frame {frame_no}: {payload.hex()}")
        if rep.lost is not None:
            print(f"  {rep.lost}")
    stats = rx.stats
    print(
        f"{stats.frames} frames, {stats.refused_frames} refused, {source.failed_frames} did not "
        f"decode, {stats.empty_frames} without a drone, {len(reports)} tracks, "
        f"{stats.messages} messages"
    )
    for reason, count in stats.refused.items():
        print(f"  refused {count}: {reason}")
    if args.json_path:
        out = {
            "video": str(args.video),
            "frames": stats.frames,
            "refused": dict(stats.refused),
            "undecodable_frames": source.failed_frames,
            "empty_frames": stats.empty_frames,
            "tracks": [
                {
                    "track_id": r.track_id,
                    "first_frame": r.first_frame,
                    "last_frame": r.last_frame,
                    "messages": [{"frame": f, "payload_hex": p.hex()} for f, p in r.messages],
                    "lost": str(r.lost) if r.lost else None,
                    "demod": vars(r.demod),
                }
                for r in reports
            ],
        }
        _write_json(args.json_path, out)
    return 0


def _write_json(path: Path, data: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    print(f"metrics written to {path}")


def cmd_simulate(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario) if args.scenario else _poc_scenario()
    if args.max_time is not None:
        sim = dataclasses.replace(scenario.sim, max_time_s=args.max_time)
        scenario = dataclasses.replace(scenario, sim=sim)
    keying = Keying(args.keying)
    if args.log:
        times, positions, ids, skipped = positions_from_logs(args.log)
        print(
            f"replaying drones {ids} over {times[-1] - times[0]:.1f} s from {len(args.log)} "
            f"log(s); {skipped} malformed lines skipped"
        )
        frames = replay_frames(times, positions, 60.0, args.hold)
        tallies = receive_trajectories(
            scenario.camera,
            frames,
            ids,
            keying,
            args.size,
            args.message_bytes,
            modulation=Modulation(args.modulation),
        )
        runs = [summarise(tallies, 60.0, "flown (log replay)")]
    else:
        policies: list[Policy] = list(POLICIES) if args.policy == "both" else [args.policy]
        runs = simulate(
            scenario,
            args.drones,
            policies,
            args.seed,
            keying,
            args.size,
            args.hold,
            message_bytes=args.message_bytes,
            runs=args.runs,
            progress=lambda line: print(line, flush=True),
            modulation=Modulation(args.modulation),
        )
    main = dict(runs[0])
    main["all"] = runs
    main["camera"] = scenario.camera.name
    main["keying"] = keying.value
    main["modulation"] = args.modulation
    main["message_bytes"] = args.message_bytes
    if args.json_path:
        _write_json(args.json_path, main)
    if args.plots:
        from edge._plots import write_plots

        paths = write_plots(runs, args.plots)
        print(f"{len(paths)} figures written to {args.plots}/")
    return 0


def _poc_scenario() -> Scenario:
    here = Path(__file__).resolve().parent.parent / "scenarios" / "poc.toml"
    if here.is_file():
        return load_scenario(here)
    return Scenario(camera=Camera.poc())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "decode":
            return cmd_decode(args)
        if args.command == "serve":
            from edge._serve_cli import cmd_serve

            return cmd_serve(args)
        return cmd_simulate(args)
    except ConnectionError as e:
        print(f"edge {args.command}: {e}", file=sys.stderr)
        return 3
    except (VideoError, SourceError, ReplayError, ScenarioError, ValueError) as e:
        print(f"edge {args.command}: {e}", file=sys.stderr)
        return 2


__all__ = ["build_parser", "main"]

if __name__ == "__main__":
    sys.exit(main())
