"""pyserial backend of :class:`LedLink` (the real Arduino, or the emulator's pty)."""

from __future__ import annotations

import asyncio
import contextlib
import threading

import serial

from led_tx._link import LedLink, LinkClosedError, LinkError
from led_tx.protocol import BAUD_RATE

__all__ = ["SerialLink"]


class SerialLink(LedLink):
    """A serial port, read by a small thread so that the event loop never blocks on it.

    pyserial asserts DTR on open, which resets an Arduino UNO (its auto-reset circuit); the
    driver then waits for the ready banner.
    """

    def __init__(self, port: str, baudrate: int = BAUD_RATE) -> None:
        self.name = port
        self.port = port
        self.baudrate = baudrate
        self._ser: serial.Serial | None = None
        self._queue: asyncio.Queue[bytes | BaseException] | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._pending = bytearray()

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    async def open(self) -> None:
        await self.close()
        loop = asyncio.get_running_loop()
        try:
            ser = await asyncio.to_thread(
                serial.Serial, self.port, self.baudrate, timeout=0.05, write_timeout=2.0
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open serial port {self.port!r}: {exc}") from exc
        self._ser = ser
        self._queue = asyncio.Queue()
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._reader, args=(ser, loop, self._queue), name=f"led-serial-{self.port}",
            daemon=True,
        )
        self._thread.start()

    def _reader(
        self,
        ser: serial.Serial,
        loop: asyncio.AbstractEventLoop,
        queue: asyncio.Queue[bytes | BaseException],
    ) -> None:
        while not self._stop.is_set():
            try:
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial's read on a port closed under it
                if not self._stop.is_set():
                    with contextlib.suppress(RuntimeError):
                        loop.call_soon_threadsafe(queue.put_nowait, exc)
                return
            if data:
                try:
                    loop.call_soon_threadsafe(queue.put_nowait, data)
                except RuntimeError:  # the loop has closed
                    return

    async def close(self) -> None:
        ser, self._ser = self._ser, None
        self._stop.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join, 1.0)
            self._thread = None
        if ser is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                await asyncio.to_thread(ser.close)
        self._pending.clear()

    async def write(self, data: bytes) -> None:
        ser = self._ser
        if ser is None:
            raise LinkClosedError(f"serial port {self.port!r} is not open")
        try:
            await asyncio.to_thread(ser.write, data)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"write to {self.port!r} failed: {exc}") from exc

    async def read(self, timeout: float) -> bytes:
        if self._queue is None or self._ser is None:
            raise LinkClosedError(f"serial port {self.port!r} is not open")
        try:
            item = await asyncio.wait_for(self._queue.get(), timeout)
        except TimeoutError:
            return b""
        chunks = [item]
        while not self._queue.empty():
            chunks.append(self._queue.get_nowait())
        out = bytearray()
        for c in chunks:
            if isinstance(c, BaseException):
                raise LinkError(f"serial port {self.port!r} failed: {c}") from c
            out += c
        return bytes(out)
