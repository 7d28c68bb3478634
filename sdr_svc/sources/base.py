"""The interface every IQ source implements."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Generic, Protocol, TypeVar

import numpy as np

T = TypeVar("T")
RETRY_S = 1.0  # the most often a missing receiver (or recording) is asked for again


class SourceError(RuntimeError):
    """The receiver did not deliver samples."""


@dataclass(frozen=True)
class IqCapture:
    t_start: float
    t_end: float
    sample_rate_hz: float
    carrier_bin: int
    iq: np.ndarray  # complex64


class IqSource(Protocol):
    def capture(self, duration_s: float) -> IqCapture:
        """Integrate for duration_s where the dish points now; return the channel's samples."""

    def close(self) -> None: ...


class Reopening(Generic[T]):
    """What a source reads from (a device, a recording), opened on demand.  After a failure it is
    asked for again at most once every RETRY_S; in between, the failure's one line is the answer."""

    def __init__(self, opener: Callable[[], T], monotonic: Callable[[], float] = time.monotonic):
        self._opener = opener
        self._monotonic = monotonic
        self.value: T | None = None
        self.error = ""
        self._tried = -1e18

    def get(self) -> T:
        """The opened value; raises SourceError with the line of why there is none."""
        if self.value is not None:
            return self.value
        if self._monotonic() - self._tried < RETRY_S:
            raise SourceError(self.error)
        self._tried = self._monotonic()
        try:
            self.value = self._opener()
        except SourceError as exc:
            self.error = str(exc)
            raise
        self.error = ""
        return self.value

    def failed(self, line: str) -> None:
        """The opened value stopped working: drop it, and wait RETRY_S before opening again."""
        self.value, self.error, self._tried = None, line, self._monotonic()

    def forget(self) -> None:
        """Drop the value; the next get() opens again at once."""
        self.value, self._tried = None, -1e18
