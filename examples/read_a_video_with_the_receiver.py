"""Read a video file with the edge receiver and print what each drone's LEDs sent.

    .venv/bin/python examples/read_a_video_with_the_receiver.py VIDEO [--modulation nrz]
                                                                [--keying colour]

``edge decode VIDEO`` does the same with every option and a JSON summary (docs/edge.md).
"""

from __future__ import annotations

import argparse

from edge import Receiver, VideoSource
from led_tx import Keying, Modulation

SYMBOL_RATE_HZ = 30.0  # the LED panels' symbols per second (led_tx's default)


def main(video: str, modulation: Modulation, keying: Keying) -> None:
    source = VideoSource(video)
    fps = source.fps if source.fps > 0 else 60.0
    receiver = Receiver(
        frame_size=source.size,
        keying=keying,
        samples_per_symbol=fps / SYMBOL_RATE_HZ,
        modulation=modulation,
    )
    for index, frame in source.frames():
        receiver.process(frame, index)
    source.close()
    for track in receiver.reports():
        print(f"track {track.track_id}: frames {track.first_frame}..{track.last_frame}, "
              f"{len(track.messages)} messages")
        for frame_no, payload in track.messages:
            print(f"  frame {frame_no}: {payload.hex()}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("video")
    parser.add_argument("--modulation", choices=[m.value for m in Modulation], default="nrz")
    parser.add_argument("--keying", choices=[k.value for k in Keying], default="colour")
    args = parser.parse_args()
    main(args.video, Modulation(args.modulation), Keying(args.keying))
