"""A session's IQ recorded as SigMF: <directory>/<session>.sigmf-data and .sigmf-meta.

Each dwell's samples are appended to the data file and flushed, then its capture and annotation are
written into the metadata in place, so a session killed at any moment leaves a valid recording of
every dwell it finished.  Rewriting the metadata whole after every dwell (as this did) costs a
dwell the whole session's metadata: 8,000 dwells (an 8-hour session's) wrote 15 GB of it.  So
the file keeps room, as JSON whitespace, at the end of its `captures` and `annotations` arrays:

    {"global": {...},
    "captures": [{...},
    {...}                         ],
    "annotations": [{...},
    {...}                         ]}

A dwell writes its two entries into that room, each with one pwrite (a process killed between
them leaves a capture without its annotation, which SigMF allows; one killed during a pwrite
cannot be: a signal is taken when the system call returns).  When the room runs out the file is
written again whole, through a temporary file that replaces it, with room for as many entries
again as it holds, so the whole session writes its metadata a few times over, not once a dwell.
close() writes it compact.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np

from sdr_svc.sigmf_format import DATA_SUFFIX, EXTENSION, META_SUFFIX, SIGMF_VERSION, WRITE_DATATYPE, iso_utc
from sdr_svc.sources.base import IqCapture
from shared.atomic import replace_atomically
from shared.protocol.messages import RecordingStarted

MIN_ROOM = 4096  # bytes of room an array starts with (a few dwells' entries)
SESSION_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")


class RecordingError(ValueError):
    """The recording cannot start or go on; says which file and why, in one line."""


def recording_paths(directory: str, session_id: str) -> tuple[Path, Path]:
    """The meta and data files of a session's recording, after checking that they can be written:
    the directory is one (or can be made under a writable one) and the session's files are new."""
    if not SESSION_NAME.fullmatch(session_id or ""):
        raise RecordingError(f"session id {session_id[:60]!r} must be a file name of letters, digits, '_', '.' and "
                             "'-' (not starting with '.')")
    if not directory:
        raise RecordingError("no directory given for the IQ recording")
    if "\0" in directory:  # no file name has one (Path.exists() says False, then mkdir raises ValueError)
        raise RecordingError(f"cannot record IQ in {directory[:80]!r}: the directory's name has a NUL character")
    try:
        d = Path(directory).expanduser().absolute()
        existing = d
        while not existing.exists():
            existing = existing.parent
        if not existing.is_dir():
            raise RecordingError(f"cannot record IQ in {d}: {existing} is not a directory")
        if not os.access(existing, os.W_OK | os.X_OK):
            raise RecordingError(f"cannot record IQ in {d}: {existing} is not writable")
        meta, data = d / (session_id + META_SUFFIX), d / (session_id + DATA_SUFFIX)
        for p in (meta, data):
            if p.exists():
                raise RecordingError(f"cannot record IQ: {p} already exists (a recording is never overwritten)")
    except RuntimeError as exc:  # expanduser: `~user` of no user on this host
        raise RecordingError(f"cannot record IQ in {directory[:80]!r}: {exc}") from None
    except OSError as exc:  # a name or a path over the system's limits (ENAMETOOLONG), a loop of links, ...
        raise RecordingError(f"cannot record IQ in {directory[:80]!r}: {exc.strerror or exc}") from None
    return meta, data


def _finite(v):
    return v if not isinstance(v, float) or math.isfinite(v) else None


class SigmfRecording:
    """One session's recording, open until close()."""

    def __init__(self, directory: str, session_id: str, sample_rate_hz: float, frequency_hz: float, hw: str):
        self.meta_path, self.data_path = recording_paths(directory, session_id)
        self.session_id = session_id
        self.frequency_hz = float(frequency_hz)
        self.hw = hw
        self.sample_rate = float(sample_rate_hz)
        self.samples = 0
        self.dwells = 0
        self._captures: list[str] = []     # the entries, serialized (ASCII: json.dumps escapes the rest)
        self._annotations: list[str] = []
        self._meta_fd: int | None = None
        self._room: dict[str, list[int]] = {}  # per array: [offset of its room, bytes of room left]
        self.meta_rewrites = 0
        try:
            self.meta_path.parent.mkdir(parents=True, exist_ok=True)
            self._data = open(self.data_path, "xb")  # exclusive: never onto another session's file
        except OSError as exc:
            raise RecordingError(f"cannot record IQ in {self.meta_path.parent}: {exc.strerror or exc}") from None
        self._write_meta()

    def _global(self) -> dict:
        return {"core:datatype": WRITE_DATATYPE, "core:sample_rate": self.sample_rate, "core:version": SIGMF_VERSION,
             "core:recorder": "beamlock sdr_svc", "core:hw": self.hw,
             "core:description": f"beamlock session {self.session_id}: one annotation per dwell",
             "core:extensions": [EXTENSION]}

    def _write_meta(self, compact: bool = False) -> None:
        """The metadata whole, through a temporary file; with room after each array unless compact."""
        self._close_meta()
        captures, annotations = ",\n".join(self._captures), ",\n".join(self._annotations)
        room_c = 0 if compact else max(MIN_ROOM, len(captures))
        room_a = 0 if compact else max(MIN_ROOM, len(annotations))
        head = '{"global": ' + json.dumps(self._global()) + ',\n"captures": [' + captures
        middle = '],\n"annotations": [' + annotations
        text = head + " " * room_c + middle + " " * room_a + "]}\n"
        replace_atomically(self.meta_path, lambda tmp: tmp.write_bytes(text.encode("ascii")))
        self.meta_rewrites += 1
        if not compact:
            self._room = {"captures": [len(head), room_c], "annotations": [len(head) + room_c + len(middle), room_a]}
            self._meta_fd = os.open(self.meta_path, os.O_WRONLY)

    def _append_meta(self, capture: str, annotation: str) -> None:
        """One dwell's entries into the room kept for them, or the file whole when it has run out."""
        sep = ",\n" if self._captures else ""  # the two arrays always hold as many entries
        texts = {"captures": sep + capture, "annotations": sep + annotation}
        self._captures.append(capture)
        self._annotations.append(annotation)
        if self._meta_fd is None or any(len(texts[name]) > self._room[name][1] for name in texts):
            self._write_meta()
            return
        for name, text in texts.items():
            room = self._room[name]
            os.pwrite(self._meta_fd, text.encode("ascii"), room[0])
            room[0] += len(text)
            room[1] -= len(text)

    def _close_meta(self) -> None:
        if self._meta_fd is not None:
            fd, self._meta_fd = self._meta_fd, None
            os.close(fd)

    def add(self, cap: IqCapture, label: str, annotation: dict) -> None:
        """Append one dwell: its samples, a capture (frequency, start time) and its annotation."""
        if cap.sample_rate_hz != self.sample_rate:
            raise RecordingError(f"{self.data_path}: a dwell at {cap.sample_rate_hz:g} S/s in a recording at "
                                 f"{self.sample_rate:g} S/s")
        iq = np.ascontiguousarray(cap.iq, dtype="<c8")
        try:
            self._data.write(iq.tobytes())
            self._data.flush()
        except OSError as exc:
            raise RecordingError(f"{self.data_path}: {exc.strerror or exc}") from None
        start = self.samples
        capture = json.dumps({"core:sample_start": start, "core:frequency": self.frequency_hz,
                              "core:datetime": iso_utc(cap.t_start)})
        ann = {"core:sample_start": start, "core:sample_count": int(iq.size), "core:label": label or "dwell"}
        ann.update({f"beamlock:{k}": _finite(v) for k, v in annotation.items() if _finite(v) is not None})
        self.samples += int(iq.size)
        self.dwells += 1
        try:
            self._append_meta(capture, json.dumps(ann, allow_nan=False))
        except OSError as exc:
            raise RecordingError(f"{self.meta_path}: {exc.strerror or exc}") from None

    def describe(self) -> dict:
        return {"session_id": self.session_id, "meta": str(self.meta_path), "data": str(self.data_path),
                "dwells": self.dwells, "samples": self.samples}

    def close(self) -> None:
        """The data file closed, the metadata written compact (left with its room if that fails: still valid)."""
        try:
            self._data.close()
        except OSError:
            pass
        try:
            self._write_meta(compact=True)
        except OSError:
            self._close_meta()


class IqRecorder:
    """The SDR service's recording commands: at most one recording, the session's, at a time."""

    def __init__(self, receiver, hw: str):
        self.receiver = receiver
        self.hw = hw
        self.current: SigmfRecording | None = None
        self.last: dict = {}

    def start(self, directory: str, session_id: str, check_only: bool) -> tuple[bool, str, RecordingStarted | None]:
        """(accepted, reason, the files).  A new start ends the recording before it."""
        try:
            if check_only:
                meta, data = recording_paths(directory, session_id)
                return True, f"can record IQ to {meta.parent}", RecordingStarted(meta=str(meta), data=str(data))
            rec = SigmfRecording(directory, session_id, self.receiver.sample_rate_hz, self.receiver.lo_hz, self.hw)
        except RecordingError as exc:
            return False, str(exc), None
        self.stop()
        self.current = rec
        return True, f"recording IQ to {rec.data_path}", RecordingStarted(meta=str(rec.meta_path), data=str(rec.data_path))

    def add(self, cap: IqCapture, label: str, annotation: dict) -> None:
        """Record a dwell (no-op when not recording).  A failure ends the recording and is raised."""
        if self.current is None:
            return
        try:
            self.current.add(cap, label, annotation)
        except RecordingError as exc:
            self.stop(error=str(exc))
            raise

    def stop(self, error: str = "") -> str:
        rec, self.current = self.current, None
        if rec is None:
            return "no IQ recording running"
        rec.close()
        self.last = rec.describe() | ({"error": error} if error else {})
        return f"IQ recording {rec.session_id} ended: {rec.dwells} dwells in {rec.data_path}"

    def state(self) -> dict:
        return {"current": self.current.describe() if self.current else None, "last": self.last}
