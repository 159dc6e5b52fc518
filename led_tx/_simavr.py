"""The firmware in simavr, for tests and benchmarks: start the harness, decode the LED waveform.

``firmware/build/led_sim`` runs the real firmware ELF on an emulated ATmega328P and bridges its
UART to a pty; the host opens that pty like the real Arduino. The harness records the WS2812
data pin with cycle time stamps; :func:`decode_ws2812` turns the record back into LED colours
and checks every bit against the WS2812B datasheet timing.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "CPU_HZ",
    "FIRMWARE_DIR",
    "LedFrame",
    "SimulatedUno",
    "TimingViolation",
    "WS2812Timing",
    "build_firmware",
    "decode_ws2812",
]

CPU_HZ = 16_000_000
FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"


@dataclass(frozen=True, slots=True)
class WS2812Timing:
    """WS2812B datasheet timing (ns) as the issue states it."""

    t0h: float = 400.0
    t1h: float = 800.0
    th_tolerance: float = 150.0
    period: float = 1250.0
    period_tolerance: float = 600.0
    latch_min: float = 280_000.0  # newer parts; older ones latch after 50 us already
    latch_old: float = 50_000.0


@dataclass(frozen=True, slots=True)
class TimingViolation:
    cycle: int
    what: str


@dataclass(slots=True)
class LedFrame:
    """One latched frame as the LEDs would show it."""

    start_cycle: int
    end_cycle: int
    rgb: npt.NDArray[np.uint8]  # (n, 3) in chain order
    violations: list[TimingViolation] = field(default_factory=list)

    @property
    def start_s(self) -> float:
        return self.start_cycle / CPU_HZ


def build_firmware(
    extra_make_args: list[str] | None = None, build_dir: str = "build"
) -> tuple[Path, Path]:
    """Run ``make -C firmware`` and return (firmware ELF, harness binary).

    ``build_dir`` (relative to firmware/) keeps variants built with other settings apart.

    Raises RuntimeError naming what is missing when the AVR toolchain or simavr is absent.
    """
    import shutil

    for tool, package in (("avr-gcc", "gcc-avr"), ("make", "make"), ("gcc", "gcc"),
                          ("pkg-config", "pkg-config")):
        if shutil.which(tool) is None:
            raise RuntimeError(f"{tool} not found: install the Debian package {package} "
                               "(scripts/setup.sh installs all of them)")
    cmd = ["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={build_dir}", *(extra_make_args or [])]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd)} failed (needs gcc-avr avr-libc simavr libsimavr-dev libelf-dev):\n"
            f"{proc.stdout}{proc.stderr}"
        )
    elf = FIRMWARE_DIR / build_dir / "led_fw.elf"
    sim = FIRMWARE_DIR / build_dir / "led_sim"
    return elf, sim


def _ring_args(elf: Path) -> list[str]:
    """Harness options that let it measure the firmware's receive ring (``ring_peak``).

    The data-space addresses of ``rx_head`` and ``rx_tail`` come from the ELF's symbol table
    (``avr-nm``, part of binutils-avr); without it the summary reports ``ring_peak`` -1.
    """
    try:
        out = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return []
    addr = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] in ("rx_head", "rx_tail"):
            addr[parts[2]] = int(parts[0], 16) & 0xFFFF  # 0x800000 marks the data space
    if len(addr) != 2:
        return []
    return ["--ring-head", hex(addr["rx_head"]), "--ring-tail", hex(addr["rx_tail"])]


class SimulatedUno:
    """An emulated Arduino UNO running the LED firmware, reachable at :attr:`port`.

    Use as a context manager; :attr:`summary` holds the harness's totals after exit, among
    them ``ring_peak``: the most bytes the firmware's 255-byte receive ring held.
    """

    def __init__(
        self,
        elf: Path,
        sim: Path,
        *,
        workdir: Path | None = None,
        rx_depth: int = 1,
        host_wait_ms: int = 0,
        host_latency_us: int = 0,
        corrupt_every: int = 0,
    ) -> None:
        self._elf = elf
        self._sim = sim
        self._own_dir = workdir is None
        self.workdir = Path(tempfile.mkdtemp(prefix="led_sim_")) if workdir is None else workdir
        self.port = str(self.workdir / "uno.pty")
        self.edges_path = self.workdir / "edges.bin"
        self.events_path = self.workdir / "events.jsonl"
        self._args = [
            *_ring_args(elf),
            "--rx-depth", str(rx_depth),
            "--host-wait-ms", str(host_wait_ms),
            "--host-latency-us", str(host_latency_us),
            "--corrupt-every", str(corrupt_every),
        ]
        self._proc: subprocess.Popen[str] | None = None
        self.summary: dict[str, Any] | None = None

    def start(self) -> SimulatedUno:
        self.log_path = self.workdir / "harness.log"
        self._log = self.log_path.open("w")
        self._proc = subprocess.Popen(
            [str(self._sim), "--elf", str(self._elf), "--pty-link", self.port,
             "--edges", str(self.edges_path), "--events", str(self.events_path), *self._args],
            stdout=subprocess.PIPE, stderr=self._log, text=True,
        )
        assert self._proc.stdout is not None
        seen = []
        for line in self._proc.stdout:  # simavr prints its own loader lines first
            if line.startswith("PTY "):
                return self
            seen.append(line)
        self._proc.wait()
        raise RuntimeError(
            f"simavr harness exited with {self._proc.returncode} before opening its pty: "
            f"{''.join(seen)}{self.log_path.read_text()}"
        )

    def stop(self) -> dict[str, Any]:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._log.close()
        summary: dict[str, Any] | None = next(
            (e for e in reversed(self.events()) if e.get("event") == "summary"), None
        )
        if summary is None:
            raise RuntimeError("simavr harness exited without a summary")
        self.summary = summary
        return summary

    def __enter__(self) -> SimulatedUno:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def events(self) -> list[dict[str, Any]]:
        if not self.events_path.exists():
            return []
        out = []
        for line in self.events_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line still being written
        return out

    def lost_bytes(self) -> list[dict[str, Any]]:
        """Bytes real hardware would have lost (register full, receiver off, during output)."""
        return [e for e in self.events() if e.get("event") == "lost"]

    def edges(self) -> npt.NDArray[np.uint64]:
        raw = self.edges_path.read_bytes() if self.edges_path.exists() else b""
        return np.frombuffer(raw[: len(raw) // 8 * 8], dtype="<u8")

    def frames(self, timing: WS2812Timing | None = None) -> list[LedFrame]:
        return decode_ws2812(self.edges(), timing)

    def wait_frames(self, count: int, timeout_s: float = 30.0) -> list[LedFrame]:
        """Wait (wall time) until at least ``count`` complete frames were recorded."""
        deadline = time.monotonic() + timeout_s
        while True:
            frames = self.frames()
            if len(frames) >= count or time.monotonic() > deadline:
                return frames
            time.sleep(0.02)

    def cleanup(self) -> None:
        if self._own_dir:
            for p in self.workdir.iterdir():
                p.unlink()
            os.rmdir(self.workdir)


def decode_ws2812(
    edges: npt.NDArray[np.uint64], timing: WS2812Timing | None = None, cpu_hz: int = CPU_HZ
) -> list[LedFrame]:
    """LED frames from a pin record ``(cycle << 1) | level``; every bit is checked.

    A frame ends at a low time of at least ``latch_min``; the record's last frame counts as
    latched (the firmware replies only after a frame is out, and the harness flushes the record
    before it passes a reply on, so a frame read after its ACK is complete).
    """
    t = timing or WS2812Timing()
    ns_per_cycle = 1e9 / cpu_hz
    ev = np.asarray(edges, dtype=np.uint64)
    if ev.size == 0:
        return []
    cycles = (ev >> np.uint64(1)).astype(np.int64)
    levels = (ev & np.uint64(1)).astype(np.int8)
    # keep changes only (the pin may be reported at its initial level)
    keep = np.ones(levels.size, dtype=bool)
    keep[1:] = levels[1:] != levels[:-1]
    cycles, levels = cycles[keep], levels[keep]
    if levels[0] == 0:
        cycles, levels = cycles[1:], levels[1:]
    if cycles.size < 2:
        return []
    rises = cycles[levels == 1]
    falls = cycles[levels == 0]
    n = min(rises.size, falls.size)
    rises, falls = rises[:n], falls[:n]
    high_ns = (falls - rises) * ns_per_cycle
    next_rise = np.append(rises[1:], np.iinfo(np.int64).max)
    low_ns = (next_rise - falls).astype(np.float64) * ns_per_cycle
    frame_end = low_ns >= t.latch_min
    frames: list[LedFrame] = []
    start = 0
    ends = np.flatnonzero(frame_end)
    for end in (int(e) for e in ends):
        sl = slice(start, end + 1)
        frames.append(_decode_frame(rises[sl], high_ns[sl], low_ns[sl], t, ns_per_cycle,
                                    int(falls[end])))
        start = end + 1
    return frames


def _decode_frame(
    rises: npt.NDArray[np.int64],
    high_ns: npt.NDArray[np.float64],
    low_ns: npt.NDArray[np.float64],
    t: WS2812Timing,
    ns_per_cycle: float,
    end_cycle: int,
) -> LedFrame:
    violations: list[TimingViolation] = []
    is0 = np.abs(high_ns - t.t0h) <= t.th_tolerance
    is1 = np.abs(high_ns - t.t1h) <= t.th_tolerance
    for i in np.flatnonzero(~(is0 | is1)):
        violations.append(TimingViolation(int(rises[i]), f"high time {high_ns[i]:.1f} ns is "
                                          f"neither T0H nor T1H (bit {i})"))
    period = high_ns[:-1] + low_ns[:-1]
    bad = np.abs(period - t.period) > t.period_tolerance
    for i in np.flatnonzero(bad):
        what = (f"low gap {low_ns[i] / 1000:.1f} us inside a frame: older WS2812 would latch "
                "here (torn frame)" if low_ns[i] >= t.latch_old else
                f"bit period {period[i]:.1f} ns outside {t.period}+-{t.period_tolerance} ns")
        violations.append(TimingViolation(int(rises[i]), f"{what} (bit {i})"))
    bits = is1.astype(np.uint8)
    if bits.size % 24:
        violations.append(TimingViolation(int(rises[0]), f"{bits.size} bits is not a whole "
                                          "number of 24-bit LEDs (torn frame)"))
        bits = bits[: bits.size // 24 * 24]
    grb = np.packbits(bits).reshape(-1, 3)
    rgb = grb[:, [1, 0, 2]].copy()
    return LedFrame(int(rises[0]), end_cycle, rgb, violations)
