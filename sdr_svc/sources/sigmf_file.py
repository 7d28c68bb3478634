"""The sigmf source: plays a SigMF recording back, one recorded dwell per capture.

The recording's annotations delimit the dwells (in sample order); one with none is cut into
consecutive blocks of `samples_per_dwell`.  A beamlock recording's annotations also carry each
dwell's times and carrier bin, so a replay hands the estimator exactly what the live session did.
A missing or unreadable recording refuses each dwell with one line (looked for again at most once a
second, so a file put there later is played); `reset` (a new session) starts it from the first dwell.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sdr_svc.sigmf_format import (DATA_SUFFIX, META_SUFFIX, SigmfFormatError, base_of, parse_iso_utc,
                                  sample_dtype, to_complex)
from sdr_svc.sources.base import IqCapture, Reopening, SourceError

MIN_DWELL_SAMPLES = 16  # the estimator's least


@dataclass(frozen=True)
class RecordedDwell:
    sample_start: int
    sample_count: int
    t_start: float
    t_end: float
    carrier_bin: int


@dataclass(frozen=True)
class Recording:
    data_path: Path
    dtype: np.dtype
    sample_rate: float
    dwells: tuple[RecordedDwell, ...]


def _number(value, what: str, lo: float = 0.0, integer: bool = False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value) and value >= lo
    if not ok or (integer and int(value) != value):
        raise SigmfFormatError(f"{what} is {value!r}, not a {'whole ' if integer else ''}number >= {lo:g}")
    return int(value) if integer else float(value)


def load_recording(path: str, samples_per_dwell: int, carrier_bin: int) -> Recording:
    """Read and check a recording's metadata; SigmfFormatError says what is wrong with which file."""
    base = base_of(path)
    meta_path, data_path = base.with_name(base.name + META_SUFFIX), base.with_name(base.name + DATA_SUFFIX)
    for p in (meta_path, data_path):
        if not p.is_file():
            raise SigmfFormatError(f"no recording at {base}: {p} is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SigmfFormatError(f"{meta_path}: not valid SigMF metadata ({' '.join(str(exc).split())})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("global"), dict):
        raise SigmfFormatError(f"{meta_path}: invalid metadata: no 'global' object")
    g = meta["global"]
    try:
        dtype = sample_dtype(g.get("core:datatype"))
        rate = _number(g.get("core:sample_rate"), "core:sample_rate", lo=1e-9)
        captures = meta.get("captures", [])
        annotations = meta.get("annotations", [])
        if not isinstance(captures, list) or not isinstance(annotations, list):
            raise SigmfFormatError("'captures' and 'annotations' must be lists")
        total = data_path.stat().st_size // (2 * dtype.itemsize)
        if data_path.stat().st_size % (2 * dtype.itemsize):
            raise SigmfFormatError(f"{data_path.name} holds a partial sample ({data_path.stat().st_size} bytes "
                                   f"of {2 * dtype.itemsize}-byte samples)")
        starts = _capture_times(captures, rate)
        dwells = _dwells(annotations, total, samples_per_dwell, carrier_bin, rate, starts)
    except SigmfFormatError as exc:
        raise SigmfFormatError(f"{meta_path}: {exc}") from None
    if not dwells:
        raise SigmfFormatError(f"{meta_path}: the recording holds no dwell (of at least {MIN_DWELL_SAMPLES} samples)")
    return Recording(data_path, dtype, rate, tuple(dwells))


def _capture_times(captures: list, rate: float) -> list[tuple[int, float]]:
    """(sample_start, unix time of that sample) of the captures that have a core:datetime."""
    out = []
    for i, c in enumerate(captures):
        if not isinstance(c, dict):
            raise SigmfFormatError(f"capture {i} is not an object")
        start = _number(c.get("core:sample_start", 0), f"capture {i} core:sample_start", integer=True)
        t = parse_iso_utc(c.get("core:datetime"))
        if t is not None:
            out.append((start, t))
    return sorted(out)


def _time_of(sample: int, rate: float, starts: list[tuple[int, float]]) -> float:
    before = [(s, t) for s, t in starts if s <= sample]
    s0, t0 = before[-1] if before else (0, 0.0)
    return t0 + (sample - s0) / rate


def _dwells(annotations: list, total: int, n: int, carrier_bin: int, rate: float,
            starts: list[tuple[int, float]]) -> list[RecordedDwell]:
    if not annotations:
        blocks = [(i * n, n, {}) for i in range(total // n)]
    else:
        blocks = []
        for i, a in enumerate(annotations):
            if not isinstance(a, dict):
                raise SigmfFormatError(f"annotation {i} is not an object")
            start = _number(a.get("core:sample_start"), f"annotation {i} core:sample_start", integer=True)
            count = _number(a.get("core:sample_count"), f"annotation {i} core:sample_count", integer=True)
            if start + count > total:
                raise SigmfFormatError(f"annotation {i} (samples {start}-{start + count}) runs past the data's "
                                       f"{total} samples")
            blocks.append((start, count, a))
        blocks.sort(key=lambda b: b[0])
    out = []
    for start, count, a in blocks:
        if count < MIN_DWELL_SAMPLES:
            continue
        t0 = a.get("beamlock:t_start")
        t0 = float(t0) if isinstance(t0, (int, float)) else _time_of(start, rate, starts)
        t1 = a.get("beamlock:t_end")
        t1 = float(t1) if isinstance(t1, (int, float)) else t0 + count / rate
        k = a.get("beamlock:carrier_bin", carrier_bin)
        k = int(k) if isinstance(k, int) and not isinstance(k, bool) else carrier_bin
        out.append(RecordedDwell(start, count, t0, t1, k % count))
    return out


class SigmfSource:
    def __init__(self, receiver, *, monotonic=time.monotonic):
        self.receiver = receiver
        self.path = receiver.sigmf_path
        self._recording: Reopening[Recording] = Reopening(self._read, monotonic)
        self._next = 0
        self._lock = threading.Lock()

    def _read(self) -> Recording:
        if not self.path:
            raise SourceError("receiver sigmf: no recording given ([receiver] sigmf_path is empty)")
        try:
            return load_recording(self.path, self.receiver.samples_per_dwell, self.receiver.carrier_bin)
        except SigmfFormatError as exc:
            raise SourceError(f"receiver sigmf: {exc}") from None

    def _load(self) -> Recording:
        return self._recording.get()

    def status(self) -> str:
        """'ok' when the recording can be played (a session's reset rewinds one that has run out)."""
        with self._lock:
            try:
                self._load()
            except SourceError as exc:
                return str(exc)
            return "ok"

    def _ran_out(self, rec: Recording) -> str:
        return (f"receiver sigmf: {base_of(self.path)} has run out of dwells ({len(rec.dwells)} played; a reset "
                "starts it again)")

    def capture(self, duration_s: float) -> IqCapture:
        with self._lock:
            rec = self._load()
            if self._next >= len(rec.dwells):
                raise SourceError(self._ran_out(rec))
            d = rec.dwells[self._next]
            try:
                raw = np.fromfile(rec.data_path, dtype=rec.dtype, count=2 * d.sample_count,
                                  offset=d.sample_start * 2 * rec.dtype.itemsize)
            except OSError as exc:
                raise SourceError(f"receiver sigmf: {rec.data_path}: {exc.strerror or exc}") from None
            if raw.size != 2 * d.sample_count:
                raise SourceError(f"receiver sigmf: {rec.data_path} is shorter than its metadata says")
            self._next += 1
        return IqCapture(d.t_start, d.t_end, rec.sample_rate, d.carrier_bin, to_complex(raw, rec.dtype))

    def reset(self) -> None:
        """A new session plays the recording from its first dwell (and reads it again: it may have grown)."""
        with self._lock:
            self._next = 0
            self._recording.forget()

    def close(self) -> None:
        pass
