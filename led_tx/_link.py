"""The byte link between the host driver and the LED controller (abstract interface)."""

from __future__ import annotations

import abc

__all__ = ["LedLink", "LinkClosedError", "LinkError"]


class LinkError(Exception):
    """The link failed: the port vanished (unplugged), could not be opened, or an I/O error."""


class LinkClosedError(LinkError):
    """An operation on a link that is not open."""


class LedLink(abc.ABC):
    """A byte stream to one LED controller, like python-can's bus: one module per backend.

    Opening a link resets the controller (the UNO's DTR auto-reset), so the controller's
    ready banner follows every :meth:`open`. Implementations never block the event loop.
    """

    #: Human-readable name of the port, for messages.
    name: str = "?"

    @abc.abstractmethod
    async def open(self) -> None:
        """Open (or reopen) the link. Raises LinkError if the port cannot be opened."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Close the link; closing a closed link does nothing."""

    @abc.abstractmethod
    async def write(self, data: bytes) -> None:
        """Send bytes. Raises LinkError when the port has gone."""

    @abc.abstractmethod
    async def read(self, timeout: float) -> bytes:
        """Bytes received so far, waiting up to ``timeout`` s for the first; b"" on timeout.

        Raises LinkError when the port has gone.
        """

    @property
    @abc.abstractmethod
    def is_open(self) -> bool: ...
