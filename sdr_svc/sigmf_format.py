"""What beamlock writes and reads of SigMF (https://sigmf.org, core namespace v1.2): file names,
sample datatypes, timestamps, and the `beamlock:` keys of a dwell's annotation."""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

import numpy as np

SIGMF_VERSION = "1.2.0"
META_SUFFIX, DATA_SUFFIX = ".sigmf-meta", ".sigmf-data"
WRITE_DATATYPE = "cf32_le"  # complex64 as the estimator sees it: a replay is bit-exact
EXTENSION = {"name": "beamlock", "version": "1.0.0", "optional": True}

_DATATYPE = re.compile(r"^c(?P<kind>[fiu])(?P<bits>8|16|32|64)(?:_(?P<endian>le|be))?$")


class SigmfFormatError(ValueError):
    """A recording beamlock cannot read; says which file and why, in one line."""


def base_of(path: str | Path) -> Path:
    """The recording's path without its SigMF suffix (either file, or the bare name, names it)."""
    p = Path(path).expanduser()
    return p.with_suffix("") if p.suffix in (META_SUFFIX, DATA_SUFFIX) else p


def sample_dtype(datatype: object) -> np.dtype:
    """numpy's dtype of one complex sample's two components, for the datatypes beamlock can read:
    complex float (cf32, cf64) and complex integer (ci8/16/32, cu8/16/32), either byte order."""
    m = _DATATYPE.match(datatype) if isinstance(datatype, str) else None
    if m is None or (m["kind"] == "f" and m["bits"] not in ("32", "64")) or \
            (m["kind"] != "f" and m["bits"] == "64") or (m["bits"] != "8" and m["endian"] is None):
        raise SigmfFormatError(f"core:datatype {datatype!r} cannot be read; beamlock reads complex samples: "
                               "cf32_le, cf64_le, ci16_le, ci32_le, ci8, cu8 (and the _be and cu16/cu32 forms)")
    order = "<" if m["endian"] in (None, "le") else ">"
    return np.dtype(f"{order}{m['kind']}{int(m['bits']) // 8}")


def to_complex(raw: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Interleaved I/Q components to complex64; unsigned integers are centred on their mid-code."""
    x = raw.astype(np.float32)
    if dtype.kind == "u":
        x -= (2 ** (8 * dtype.itemsize) - 1) / 2
    return (x[0::2] + 1j * x[1::2]).astype(np.complex64)


def iso_utc(t: float) -> str:
    """core:datetime: ISO 8601 in UTC with a Z."""
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def parse_iso_utc(text: object) -> float | None:
    if not isinstance(text, str):
        return None
    try:
        d = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    return (d if d.tzinfo else d.replace(tzinfo=dt.timezone.utc)).timestamp()
