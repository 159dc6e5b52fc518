"""Finding the LED controller's serial port by USB VID:PID."""

from __future__ import annotations

from dataclasses import dataclass

from serial.tools import list_ports

__all__ = ["KNOWN_BOARDS", "PortInfo", "find_ports"]

#: USB IDs of Arduino UNO boards and the common clones' USB bridges.
KNOWN_BOARDS: dict[tuple[int, int], str] = {
    (0x2341, 0x0043): "Arduino UNO R3 (ATmega16U2)",
    (0x2341, 0x0001): "Arduino UNO (ATmega8U2)",
    (0x2341, 0x0243): "Arduino UNO R3 (ATmega16U2, later)",
    (0x2A03, 0x0043): "Arduino UNO R3 (arduino.org)",
    (0x1A86, 0x7523): "UNO clone (CH340)",
    (0x1A86, 0x55D4): "UNO clone (CH9102)",
    (0x0403, 0x6001): "UNO clone (FTDI FT232R)",
    (0x10C4, 0xEA60): "UNO clone (CP210x)",
}


@dataclass(frozen=True, slots=True)
class PortInfo:
    device: str
    vid: int
    pid: int
    board: str
    serial_number: str | None
    description: str

    @property
    def usb_id(self) -> str:
        return f"{self.vid:04x}:{self.pid:04x}"


def find_ports(extra_ids: dict[tuple[int, int], str] | None = None) -> list[PortInfo]:
    """Serial ports whose USB VID:PID is a known UNO or clone bridge, sorted by device."""
    known = dict(KNOWN_BOARDS)
    if extra_ids:
        known.update(extra_ids)
    found: list[PortInfo] = []
    for p in list_ports.comports():
        if p.vid is None or p.pid is None:
            continue
        board = known.get((p.vid, p.pid))
        if board is None:
            continue
        found.append(PortInfo(p.device, p.vid, p.pid, board, p.serial_number,
                              p.description or ""))
    return sorted(found, key=lambda i: i.device)
