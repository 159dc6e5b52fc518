"""Host side of the drone LED transmitter: LED frames, serial link to the Arduino UNO.

Pure core: :mod:`led_tx.layout` (panels to chain), :mod:`led_tx.pilot` and
:mod:`led_tx.nrz` (data to LED symbols and back: two modulations, chosen with
:class:`Modulation`), :mod:`led_tx.power` (current cap), :mod:`led_tx.protocol` (serial packets).
I/O: :class:`LedTransmitter` over a :class:`LedLink` (:class:`SerialLink` for the real board or
the emulator's pty, :class:`VirtualLink` in-process for tests).
"""

from led_tx._driver import LedTransmitter, LedTxError, ProtocolMismatchError, SendPolicy, TxStats
from led_tx._link import LedLink, LinkClosedError, LinkError
from led_tx._ports import KNOWN_BOARDS, PortInfo, find_ports
from led_tx._serial_link import SerialLink
from led_tx._virtual_link import VirtualLink, VirtualUno
from led_tx.layout import ChainOrder, PanelLayout
from led_tx.modulations import (
    DEFAULT_KEYING,
    DEFAULT_MODULATION,
    Modulation,
    make_demodulator,
    make_modulator,
    modulation_of,
)
from led_tx.nrz import NrzDemodulator, NrzModulator, NrzStats, nrz_bit_rates
from led_tx.pilot import (
    MIN_CELL_PX,
    BitRate,
    CellLayout,
    Demodulator,
    Keying,
    Modulator,
    bit_rates,
    cells_to_grid,
    choose_cell_layout,
    find_orientation,
)
from led_tx.power import DEFAULT_BUDGET_A, CapResult, cap_current, estimate_current_a
from led_tx.protocol import (
    BAUD_RATE,
    PROTOCOL_VERSION,
    Ack,
    Banner,
    FirmwareStats,
    Nak,
    NakReason,
)

__all__ = [
    "BAUD_RATE",
    "DEFAULT_BUDGET_A",
    "DEFAULT_KEYING",
    "DEFAULT_MODULATION",
    "KNOWN_BOARDS",
    "MIN_CELL_PX",
    "PROTOCOL_VERSION",
    "Ack",
    "Banner",
    "BitRate",
    "CapResult",
    "CellLayout",
    "ChainOrder",
    "Demodulator",
    "FirmwareStats",
    "Keying",
    "LedLink",
    "LedTransmitter",
    "LedTxError",
    "LinkClosedError",
    "LinkError",
    "Modulation",
    "Modulator",
    "Nak",
    "NakReason",
    "NrzDemodulator",
    "NrzModulator",
    "NrzStats",
    "PanelLayout",
    "PortInfo",
    "ProtocolMismatchError",
    "SendPolicy",
    "SerialLink",
    "TxStats",
    "VirtualLink",
    "VirtualUno",
    "bit_rates",
    "cap_current",
    "cells_to_grid",
    "choose_cell_layout",
    "estimate_current_a",
    "find_orientation",
    "find_ports",
    "make_demodulator",
    "make_modulator",
    "modulation_of",
    "nrz_bit_rates",
]
