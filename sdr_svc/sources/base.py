"""The interface every IQ source implements."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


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
