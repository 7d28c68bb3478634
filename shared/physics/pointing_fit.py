"""Learning a pointing model (shared/physics/pointing_model.py) from measured offsets, by least squares.

A sample is an axis position (where the encoders were) and the offset (d1, d2) the model must
give there: the axis angles of where the target really was minus those of where the mount
pointed to have it on the beam's peak.  Closed-loop tracking measures them at every step
(agent_svc/pointing.py).  The model is linear in its coefficients, so

    minimise  sum_i | W_i (D(a_i) c - d_i) |^2

with D the design matrix and W_i weighing the first axis' offset by cos s (shared/physics/pointing_model.py:
a step of the first axis is worth cos s on the sky), so every sample counts by what it is on the sky
and the noise is the same in both rows.

Standard errors come from the residuals: cov = tau s^2 (A^T A)^-1 with s^2 = RSS / (m - k).  The
samples of one session are not independent: a tracker's estimate is a filter's, whose error
wanders slowly from step to step, and stays a little off for a whole track (its lag on that
track's motion).  For regressors that change slowly along a track (a session covers a small
patch of sky), the variance of a coefficient is then tau times what independent samples would
give, tau the errors' integrated autocorrelation time in samples; it is measured on the residuals
of each session (:func:`correlation_time`).  A session's own offset shows in the residuals only
if there are more sessions than terms, which is what a well-determined model needs anyway.

A term the samples cannot determine (too few, or terms that move together over the part of the sky
sampled: every term but the index offsets is constant near the first axis' equator for a short
track) is an error that names it: :class:`UndeterminedTerms`.  The test is the condition number of
the weighted design matrix with its columns scaled to unit length (so a term's units do not count),
and the terms named are those that carry the weakest direction.  :func:`fit_determined` leaves such
terms out until the rest are determined, and then those known no better than MAX_STD_ERROR_DEG:
what a model learning over sessions uses until the sky is covered.

A few steps where a tracker lost the source would pull a least-squares fit far off, so samples
whose miss on the sky is more than CLIP_SIGMA robust sigmas from the fit are left out and the fit
is done again (twice at most); the robust sigma is the median miss over sqrt(2 ln 2), a 2-D
Gaussian's.

Pure numpy, no I/O: samples and fits turn into plain maps (JSON-friendly) and back, checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from shared.physics.pointing_model import (PointingModel, PointingModelError, check_terms, design_matrix, first_and_second,
                                   terms_of)

MAX_CONDITION = 1e3     # a scaled design matrix worse than this leaves some term undetermined
MAX_STD_ERROR_DEG = 0.02  # fit_determined: a term known no better than this is left out
CLIP_SIGMA = 5.0        # samples this many robust sigmas off the fit are outliers
CLIP_FLOOR_DEG = 0.003  # ...but never closer than this (a noiseless fit would clip everything)
MAX_LAG = 400           # the residuals' autocorrelation is summed over at most this many samples
MAX_SAMPLES = 50_000    # the oldest go first: a mount changes (a new feed, a re-levelled base)
FIELDS = ("axis1_deg", "axis2_deg", "d1_deg", "d2_deg", "t", "session")


class PointingDataError(ValueError):
    """Samples or a fit that cannot be read back (a damaged file); says what is wrong."""


class UndeterminedTerms(ValueError):
    """The samples cannot determine some terms; `terms` names them."""

    def __init__(self, message: str, terms: tuple[str, ...]):
        super().__init__(message)
        self.terms = terms


@dataclass
class PointingSamples:
    """Measured offsets of one mount (its geometry), in the order they were taken."""

    geometry: str
    axis1_deg: list[float] = field(default_factory=list)
    axis2_deg: list[float] = field(default_factory=list)
    d1_deg: list[float] = field(default_factory=list)
    d2_deg: list[float] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    session: list[str] = field(default_factory=list)

    def __post_init__(self):
        terms_of(self.geometry)

    def __len__(self) -> int:
        return len(self.axis1_deg)

    def add(self, axis1_deg: float, axis2_deg: float, d1_deg: float, d2_deg: float, t: float = 0.0,
            session: str = "") -> bool:
        """One sample; a non-finite one is not taken (returns False)."""
        values = (float(axis1_deg), float(axis2_deg), float(d1_deg), float(d2_deg), float(t))
        if not all(math.isfinite(v) for v in values):
            return False
        for name, v in zip(FIELDS, values):
            getattr(self, name).append(v)
        self.session.append(str(session))
        if len(self) > MAX_SAMPLES:
            for name in FIELDS:
                del getattr(self, name)[: len(self) - MAX_SAMPLES]
        return True

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return tuple(np.asarray(getattr(self, n), dtype=float) for n in FIELDS[:4])

    @property
    def sessions(self) -> list[str]:
        """The sessions sampled, in order."""
        return list(dict.fromkeys(self.session))

    def to_dict(self) -> dict:
        return {"geometry": self.geometry, **{n: list(getattr(self, n)) for n in FIELDS}}

    @classmethod
    def from_dict(cls, raw: Any) -> "PointingSamples":
        if not isinstance(raw, Mapping):
            raise PointingDataError(f"samples must be a map, got {type(raw).__name__}")
        geometry = raw.get("geometry")
        if geometry not in ("xy", "azel"):
            raise PointingDataError(f"samples' geometry must be 'xy' or 'azel', got {str(geometry)[:40]!r}")
        columns = {}
        for name in FIELDS:
            col = raw.get(name)
            if not isinstance(col, list):
                raise PointingDataError(f"samples' {name} must be a list, got {type(col).__name__}")
            columns[name] = col
        lengths = {len(c) for c in columns.values()}
        if len(lengths) != 1:
            raise PointingDataError("samples' columns differ in length: "
                                    + ", ".join(f"{n} {len(c)}" for n, c in columns.items()))
        for name in FIELDS[:5]:
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       for v in columns[name]):
                raise PointingDataError(f"samples' {name} must hold finite numbers")
        if not all(isinstance(v, str) for v in columns["session"]):
            raise PointingDataError("samples' session must hold strings")
        out = cls(geometry)
        for name in FIELDS:
            getattr(out, name).extend(columns[name][-MAX_SAMPLES:])
        return out


@dataclass(frozen=True)
class PointingFit:
    """Fitted coefficients (degrees) with their standard errors, and how well the model fits."""

    geometry: str
    terms: tuple[str, ...]
    coefficients: dict[str, float]
    std_errors: dict[str, float]
    covariance: tuple[tuple[float, ...], ...]
    samples: int          # the samples the fit used (outliers left out)
    outliers: int
    rms_deg: float        # on the sky, per axis
    tau: float            # the residuals' correlation time in samples (the covariance's factor)
    condition: float

    def model(self) -> PointingModel:
        return PointingModel(self.geometry, dict(self.coefficients))

    def to_dict(self) -> dict:
        return {"geometry": self.geometry, "terms": list(self.terms), "coefficients": dict(self.coefficients),
                "std_errors": dict(self.std_errors), "covariance": [list(r) for r in self.covariance],
                "samples": self.samples, "outliers": self.outliers, "rms_deg": self.rms_deg, "tau": self.tau,
                "condition": self.condition}

    @classmethod
    def from_dict(cls, raw: Any) -> "PointingFit":
        if not isinstance(raw, Mapping):
            raise PointingDataError(f"a fit must be a map, got {type(raw).__name__}")
        try:
            geometry = str(raw["geometry"])
            terms = check_terms(geometry, [str(t) for t in raw["terms"]])
            coefficients = {t: float(raw["coefficients"][t]) for t in terms}
            std_errors = {t: float(raw["std_errors"][t]) for t in terms}
            covariance = tuple(tuple(float(v) for v in row) for row in raw["covariance"])
            fit = cls(geometry, terms, coefficients, std_errors, covariance, int(raw["samples"]),
                      int(raw["outliers"]), float(raw["rms_deg"]), float(raw["tau"]), float(raw["condition"]))
        except (KeyError, TypeError, ValueError, PointingModelError) as exc:
            raise PointingDataError(f"a fit that cannot be read: {type(exc).__name__} {exc}") from None
        if len(covariance) != len(terms) or any(len(r) != len(terms) for r in covariance):
            raise PointingDataError("a fit's covariance does not match its terms")
        numbers = [*coefficients.values(), *std_errors.values(), fit.rms_deg, fit.tau]
        if not all(math.isfinite(v) for v in numbers):
            raise PointingDataError("a fit with a coefficient, error or rms that is not finite")
        return fit


def weighted_system(geometry: str, axis1, axis2, d1, d2, terms: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(A, b), 2n rows (sample i's axis 1 then axis 2), each row in degrees on the sky."""
    D = design_matrix(geometry, axis1, axis2, terms)            # (n, 2, k)
    _, s = first_and_second(geometry, axis1, axis2)
    w = np.ones(D.shape[:2])
    w[:, 1 if geometry == "xy" else 0] = np.cos(s)             # the first axis' row: cos s on the sky
    A = (D * w[..., None]).reshape(-1, D.shape[-1])
    b = (np.stack([d1, d2], axis=-1) * w).reshape(-1)
    return A, b


def _conditioning(A: np.ndarray, terms: Sequence[str], max_condition: float) -> tuple[float, tuple[str, ...]]:
    """The scaled condition number, and the terms of its weak directions (empty if it is fine)."""
    norms = np.linalg.norm(A, axis=0)
    if A.shape[0] < A.shape[1] or np.any(norms == 0):
        weak = tuple(t for t, n in zip(terms, norms) if n == 0) or tuple(terms)
        return math.inf, weak
    _, sv, vt = np.linalg.svd(A / norms, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if cond <= max_condition:
        return cond, ()
    # The directions the samples hardly see, and the terms that carry them.
    weak_dirs = vt[sv < sv[0] / max_condition]
    weight = np.max(np.abs(weak_dirs), axis=0)
    order = np.argsort(-weight)
    named = [terms[i] for i in order if weight[i] >= 0.3 * weight[order[0]]]
    return cond, tuple(t for t in terms if t in named)


def fit_samples(samples: PointingSamples, terms: Sequence[str] | None = None,
                max_condition: float = MAX_CONDITION) -> PointingFit:
    """The least-squares coefficients of `terms` (all of the geometry's when None) with standard
    errors; UndeterminedTerms when the samples cannot determine some of them."""
    geometry = samples.geometry
    names = check_terms(geometry, terms)
    a1, a2, d1, d2 = samples.arrays()
    n = len(a1)
    if 2 * n <= len(names):
        raise UndeterminedTerms(f"{n} sample(s) cannot determine {len(names)} term(s) "
                                f"({', '.join(names)}): more are needed than half the terms", names)
    keep = np.ones(n, dtype=bool)
    for _ in range(3):
        A, b = weighted_system(geometry, a1[keep], a2[keep], d1[keep], d2[keep], names)
        cond, weak = _conditioning(A, names, max_condition)
        if weak:
            raise UndeterminedTerms(
                f"the samples cannot determine term(s) {', '.join(weak)} (condition number {cond:.3g} > "
                f"{max_condition:g}): over the sky sampled so far they move together with the others; "
                "sample more of the sky (other sources, other hours) or fit without them", weak)
        c, *_ = np.linalg.lstsq(A, b, rcond=None)
        A_all, b_all = weighted_system(geometry, a1, a2, d1, d2, names)
        r_all = (A_all @ c - b_all).reshape(n, 2)
        miss = np.hypot(r_all[:, 0], r_all[:, 1])
        # Per axis: the median of a 2-D Gaussian miss is sigma sqrt(2 ln 2) (Rayleigh).
        sigma = float(np.median(miss[keep])) / math.sqrt(2 * math.log(2))
        new_keep = miss <= max(CLIP_SIGMA * sigma, CLIP_FLOOR_DEG)
        if np.array_equal(new_keep, keep) or 2 * int(new_keep.sum()) <= len(names):
            break
        keep = new_keep
    A, b = weighted_system(geometry, a1[keep], a2[keep], d1[keep], d2[keep], names)
    cond, weak = _conditioning(A, names, max_condition)
    if weak:
        raise UndeterminedTerms(f"the samples left after outliers cannot determine term(s) {', '.join(weak)}", weak)
    c, *_ = np.linalg.lstsq(A, b, rcond=None)
    r = (A @ c - b).reshape(-1, 2)
    m, k = A.shape
    dof = max(m - k, 1)
    s2 = float(r.reshape(-1) @ r.reshape(-1)) / dof
    sessions = np.asarray(samples.session, dtype=object)[keep]
    tau = correlation_time(r, sessions)
    cov = np.linalg.inv(A.T @ A) * s2 * tau
    se = np.sqrt(np.diag(cov))
    return PointingFit(geometry, names, {t: float(v) for t, v in zip(names, c)},
                       {t: float(v) for t, v in zip(names, se)}, tuple(tuple(float(v) for v in row) for row in cov),
                       int(keep.sum()), int(n - keep.sum()), math.sqrt(s2), tau, cond)


def correlation_time(r: np.ndarray, sessions: np.ndarray) -> float:
    """The residuals' integrated autocorrelation time, in samples: 1 + 2 sum_k rho_k, rho_k the
    correlation of residuals k samples apart in the same session (both axes pooled).  Summed as
    Geyer's initial positive sequence: -1 + 2 sum_m (rho_2m + rho_2m+1), rho_0 = 1, up to the first
    pair that is not positive (the noisy tail is left out).  At least 1; at most the longest
    session, so that a session never counts for less than one independent sample."""
    den = float(np.sum(r * r))
    if len(r) < 3 or den <= 0:
        return 1.0
    longest = int(np.unique(sessions, return_counts=True)[1].max())
    rho = [1.0]
    for k in range(1, min(longest, MAX_LAG)):
        same = sessions[k:] == sessions[:-k]
        rho.append(float(np.sum(r[k:][same] * r[:-k][same])) / den if np.any(same) else 0.0)
    total = 0.0
    for m in range(0, len(rho) - 1, 2):
        pair = rho[m] + rho[m + 1]
        if pair <= 0:
            break
        total += pair
    return float(min(max(2.0 * total - 1.0, 1.0), longest))


def fit_determined(samples: PointingSamples, terms: Sequence[str] | None = None,
                   max_condition: float = MAX_CONDITION,
                   max_std_error_deg: float = MAX_STD_ERROR_DEG) -> tuple[PointingFit | None, tuple[str, ...]]:
    """fit_samples on the terms the samples determine.  A term the samples cannot tell from the others
    (UndeterminedTerms) is left out, the weakest first and the index offsets last, until the rest are
    determined; then the terms other than the index offsets whose standard error is over
    `max_std_error_deg` are left out too, all at once, and the rest fitted again.  A model of badly
    known terms would point worse, away from the sky sampled, than one without them.  (Once, not
    again and again: the residuals of a model without some terms carry those terms along each track,
    which inflates every error and would leave out one term after another.)  Returns (the fit, or
    None when no term is determined; the terms left out)."""
    names = list(check_terms(samples.geometry, terms))
    index_terms = terms_of(samples.geometry)[:2]
    dropped: list[str] = []
    while names:
        try:
            fit = fit_samples(samples, names, max_condition)
        except UndeterminedTerms as exc:
            weak = [t for t in exc.terms if t in names]
            pick = next((t for t in reversed(names) if t in weak and t not in index_terms), None)
            pick = pick or next((t for t in reversed(names) if t not in index_terms), None) or names[-1]
            names.remove(pick)
            dropped.append(pick)
            continue
        loose = [t for t in names if t not in index_terms and fit.std_errors[t] > max_std_error_deg]
        if not loose:
            return fit, tuple(dropped)
        kept = [t for t in names if t not in loose]
        return (fit_samples(samples, kept, max_condition) if kept else None), tuple(dropped + loose)
    return None, tuple(dropped)
