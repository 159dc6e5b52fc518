"""The two modulations, selectable by configuration.

* :attr:`Modulation.PILOT` (:mod:`led_tx.pilot`, issue 4): pilots, tear guard and a
  symbol counter in every multi-cell symbol, line codes in WHOLE; every grid decodes on its
  own. 24-36 % of the raw ceiling.
* :attr:`Modulation.NRZ` (:mod:`led_tx.nrz`): every cell carries whitened data in every
  symbol; the receiver recovers the symbol timing from the transitions. About 90 % of the raw
  ceiling with 128-byte messages.

Both ends must be configured with the same modulation (and keying). :data:`DEFAULT_MODULATION`
is the one every command line defaults to, transmitters (``led-tx send``, ``flight run
--led-port``) and receivers (``edge decode``, ``edge simulate``) alike, so that a default sender
and a default receiver agree.
"""

from __future__ import annotations

import enum
from typing import Any

from led_tx.layout import PanelLayout
from led_tx.nrz import NrzDemodulator, NrzModulator
from led_tx.pilot import CellLayout, Demodulator, Keying, Modulator

__all__ = [
    "AnyDemodulator",
    "AnyModulator",
    "DEFAULT_KEYING",
    "DEFAULT_MODULATION",
    "Modulation",
    "make_demodulator",
    "make_modulator",
    "modulation_of",
]

AnyModulator = Modulator | NrzModulator
AnyDemodulator = Demodulator | NrzDemodulator


class Modulation(enum.StrEnum):
    """Which modulation a transmitter and its receiver use."""

    PILOT = "pilot"
    """Pilot cells, symbol counter and WHOLE line codes (:class:`led_tx.Modulator`)."""
    NRZ = "nrz"
    """Scrambled NRZ, timing from transitions (:class:`led_tx.nrz.NrzModulator`)."""


DEFAULT_MODULATION = Modulation.NRZ
#: The keying both ends use unless told otherwise: on-off, in the configured colour (issue 4).
DEFAULT_KEYING = Keying.OOK
"""The modulation of every command line's default (transmit and receive side)."""


def make_modulator(
    modulation: Modulation | str,
    layout: PanelLayout | None = None,
    cell_layout: CellLayout = CellLayout.PANELS,
    keying: Keying = Keying.OOK,
    **kwargs: Any,
) -> AnyModulator:
    """A modulator of ``modulation`` (keyword arguments as :class:`led_tx.Modulator`)."""
    if Modulation(modulation) is Modulation.NRZ:
        return NrzModulator(layout, cell_layout, keying, **kwargs)
    return Modulator(layout, cell_layout, keying, **kwargs)


def make_demodulator(
    modulation: Modulation | str,
    layout: PanelLayout | None = None,
    keying: Keying = Keying.OOK,
    samples_per_symbol: float = 2.0,
    **kwargs: Any,
) -> AnyDemodulator:
    """A demodulator of ``modulation`` (keyword arguments as its class takes them)."""
    if Modulation(modulation) is Modulation.NRZ:
        return NrzDemodulator(layout, keying, samples_per_symbol, **kwargs)
    return Demodulator(layout, keying, samples_per_symbol, **kwargs)


def modulation_of(modulator: AnyModulator) -> Modulation:
    """The modulation a modulator implements."""
    return Modulation.NRZ if isinstance(modulator, NrzModulator) else Modulation.PILOT
