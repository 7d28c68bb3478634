"""The 21 cm hydrogen line: a source's HI profile and the Doppler arithmetic of its frequencies.

Pure numpy, no I/O.  The simulator puts a profile into the receiver's band
(sim_svc/world.py) and the SDR service reads it back out of a spectrum
(sdr_svc/spectrum.py); both convert with the functions here, so the two sides
cannot disagree about a sign or a convention.

Velocities are radio-convention (v = c (1 - f / f_rest), the convention of
HI work and of FITS's VRAD), in km/s.  A velocity frame's correction `corr`
(LSRK minus topocentric radial velocity towards a direction, from
shared/physics/lsrk.py) moves a frequency by the observer's Doppler factor:

    f_topo = f_lsrk * (1 + corr / c)          f_lsrk = f_topo / (1 + corr / c)

(first order in corr / c ~ 1e-4; the neglected terms are ~0.02 km/s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HI_REST_HZ = 1420.405751768e6  # the hyperfine transition of neutral hydrogen
C_KMS = 299792.458


def radio_velocity_kms(freq_hz, rest_hz: float = HI_REST_HZ):
    """Radio-convention velocity (km/s) of a frequency in the frame it was measured in."""
    return C_KMS * (1.0 - np.asarray(freq_hz, dtype=float) / rest_hz)


def radio_frequency_hz(velocity_kms, rest_hz: float = HI_REST_HZ):
    """Inverse of :func:`radio_velocity_kms`."""
    return rest_hz * (1.0 - np.asarray(velocity_kms, dtype=float) / C_KMS)


def topocentric_hz(f_lsrk_hz, correction_kms: float):
    """Where a frequency in the LSRK frame is received by an observer with this correction."""
    return np.asarray(f_lsrk_hz, dtype=float) * (1.0 + correction_kms / C_KMS)


def lsrk_hz(f_topo_hz, correction_kms: float):
    """Inverse of :func:`topocentric_hz`: the LSRK frequency of a received one."""
    return np.asarray(f_topo_hz, dtype=float) / (1.0 + correction_kms / C_KMS)


@dataclass(frozen=True)
class HiProfile:
    """A galaxy's global HI profile, double-horned as a rotating disc's is.

    Brightness (peak = 1) against LSRK radio velocity v, with x = (v - systemic) / half_width:

        B(v) ~ (1 + tanh((1 + x) h / edge)) (1 + tanh((1 - x) h / edge)) / 4 * (1 + horn x^2)

    two soft edges (the disc's outer rotation speed, blurred by its gas dispersion over
    `edge_kms`) and horns rising `horn` above the centre (the flat rotation curve piles
    emission up at the extreme velocities); in the spirit of the "busy function"
    (Westmeier et al. 2014, MNRAS 438, 1176), with tanh for erf to stay in numpy.
    """

    name: str
    systemic_kms: float  # LSRK, radio
    half_width_kms: float
    edge_kms: float
    horn: float

    def shape(self, velocity_kms) -> np.ndarray:
        x = (np.asarray(velocity_kms, dtype=float) - self.systemic_kms) / self.half_width_kms
        s = self.half_width_kms / self.edge_kms
        return 0.25 * (1 + np.tanh((1 + x) * s)) * (1 + np.tanh((1 - x) * s)) * (1 + self.horn * x * x)

    @property
    def peak(self) -> float:
        return _peak(self)

    def brightness(self, velocity_kms) -> np.ndarray:
        """The line's brightness at LSRK radio velocities, relative to its peak (the horns)."""
        return self.shape(velocity_kms) / self.peak

    def width_at(self, fraction: float = 0.5) -> tuple[float, float]:
        """The velocities (low, high) where the profile falls to `fraction` of its peak (W50 at 0.5)."""
        v = self.systemic_kms + np.linspace(-2.0, 2.0, 40001) * self.half_width_kms
        above = np.nonzero(self.brightness(v) >= fraction)[0]
        return float(v[above[0]]), float(v[above[-1]])


_PEAKS: dict[HiProfile, float] = {}


def _peak(p: HiProfile) -> float:
    if p not in _PEAKS:
        v = p.systemic_kms + np.linspace(-1.5, 1.5, 30001) * p.half_width_kms
        _PEAKS[p] = float(np.max(p.shape(v)))
    return _PEAKS[p]


# M33 (the Triangulum galaxy), as single-dish surveys see its whole disc: heliocentric systemic
# velocity -179 km/s (RC3, de Vaucouleurs et al. 1991, as NED lists it; the HI of Corbelli &
# Schneider 1997, ApJ 479, 244 and Putman et al. 2009, ApJ 703, 1486 agrees within a few km/s)
# and a double-horned profile with W50 about 200 km/s, its emission spanning roughly -290 to
# -70 km/s.  In LSRK the Sun's motion adds (V_OFFSET_LSRK . n) = -0.6 km/s towards M33, and
# radio against optical convention -0.1 km/s: -179.7 km/s.  Published-like values, from memory,
# not a fit to a published spectrum; symmetric, where the real horns differ a little.
M33 = HiProfile("M33", systemic_kms=-179.7, half_width_kms=98.0, edge_kms=12.0, horn=0.8)

PROFILES: dict[str, HiProfile] = {"M33": M33}
