"""Scores of a tracking session: the figures the issues and the paper quote."""

from __future__ import annotations

import math

import numpy as np


def error_stats(errors_deg) -> dict:
    """MAE, max, RMS and SD (population) of pointing errors in degrees; NaN entries are ignored."""
    e = np.asarray([v for v in errors_deg if v is not None and math.isfinite(v)], dtype=float)
    if e.size == 0:
        return {"mae_deg": None, "max_deg": None, "rms_deg": None, "sd_deg": None, "n": 0}
    return {"mae_deg": float(np.mean(np.abs(e))), "max_deg": float(np.max(np.abs(e))),
            "rms_deg": float(np.sqrt(np.mean(e * e))), "sd_deg": float(np.std(e)), "n": int(e.size)}


def mean_db(values_db) -> float | None:
    v = [x for x in values_db if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else None
