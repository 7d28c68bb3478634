"""A receiver that may not be there: opened on the first capture, re-opened after a failure at most
once a second, so the service starts without it, refuses each dwell with one line naming the device,
and picks up a receiver plugged in later.

A dwell is one block of `samples_per_dwell` samples at `sample_rate_hz`, as the simulator gives it:
the block is read at the start of the dwell (after dropping what the driver buffered while the dish
moved), then the rest of the dwell's duration is waited out, so a dwell takes the time it was asked
for on the wall clock a real session runs on.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Protocol

import numpy as np

from sdr_svc.sources.base import IqCapture, Reopening, SourceError
from sdr_svc.sources.decimate import decimate, needed

log = logging.getLogger(__name__)


class Driver(Protocol):
    """An opened device: reads raw samples at the device rate."""

    def read(self, n: int) -> np.ndarray: ...

    def close(self) -> None: ...


class DeviceSource:
    """The IqSource of a real receiver, around `opener` (raises SourceError with the one line)."""

    def __init__(self, name: str, receiver, opener: Callable[[], Driver], *, clock=time.time, sleep=time.sleep,
                 monotonic=time.monotonic):
        self.name = name
        self.receiver = receiver
        self._device: Reopening[Driver] = Reopening(opener, monotonic)
        self._lock = threading.Lock()
        self._clock, self._sleep = clock, sleep

    def _open(self) -> Driver:
        had, was_open = self._device.error, self._device.value is not None
        try:
            driver = self._device.get()
        except SourceError as exc:
            if str(exc) != had:  # log a change, not every refused dwell
                log.warning("%s", exc)
            raise
        if had and not was_open:
            log.info("receiver %s: the device answers now", self.name)
        return driver

    def status(self) -> str:
        """'ok', or the one line of why there are no samples (tries to open, at most once a second)."""
        with self._lock:
            try:
                self._open()
            except SourceError as exc:
                return str(exc)
            return "ok"

    def capture(self, duration_s: float) -> IqCapture:
        r = self.receiver
        with self._lock:
            driver = self._open()
            t0 = self._clock()
            try:
                raw = driver.read(needed(r.samples_per_dwell, r.decimation))
            except Exception as exc:  # the device went away mid-session: close, and open again next time
                line = f"receiver {self.name}: read failed ({_one_line(exc)})"
                self._close_driver()
                self._device.failed(line)
                log.warning("%s", line)
                raise SourceError(line) from None
        iq = decimate(raw, r.samples_per_dwell, r.decimation)
        left = duration_s - (self._clock() - t0)
        if left > 0:
            self._sleep(left)
        return IqCapture(t0, max(self._clock(), t0 + duration_s), r.sample_rate_hz, r.carrier_bin, iq)

    def _close_driver(self) -> None:
        driver = self._device.value
        self._device.forget()
        if driver is not None:
            try:
                driver.close()
            except Exception:  # closing a device that is gone may fail too; it is gone either way
                pass

    def close(self) -> None:
        with self._lock:
            self._close_driver()


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:300]
