"""A dwell's spectrum as a FITS file (astropy.io.fits), one file per dwell, written atomically.

The primary HDU is the averaged power spectrum (power per sample, the receiver's
units), the LINE extension the same channels over the fitted baseline minus one
(T_line / T_sys).  Both carry a linear frequency axis in the LSRK frame:

    CTYPE1 'FREQ'  CUNIT1 'Hz'  CRPIX1 = M/2 + 1 (the LO's channel)  CRVAL1 = its LSRK frequency
    CDELT1 = (sample rate / M) / (1 + corr / c)                       RESTFRQ, SPECSYS 'LSRK'

(the channels are evenly spaced in topocentric frequency, and the frame's
Doppler factor scales them evenly), with SSYSOBS 'TOPOCENT' and VELOSYS, the
observer's radial velocity relative to the LSRK (m/s, receding positive, so
-corr), as FITS WCS paper III has them.  The pointing (AZ, EL, RA, DEC, the
mount's measured X/Y and commanded X/Y), DATE-OBS, the site (OBSGEO-*), the
dwell's id and label and the line's SNR are header keys.  A dwell without a
pointing has SPECSYS 'TOPOCENT' and no pointing keys.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from sdr_svc.spectrum import LineSpectrum
from shared.atomic import replace_atomically
from shared.physics.hi_line import C_KMS


def file_name(spec: LineSpectrum, dwell_id: int) -> str:
    stamp = dt.datetime.fromtimestamp(spec.t_start, dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%f")[:-3]
    return f"hi-{stamp}Z-dwell{dwell_id:06d}.fits"


def header_cards(spec: LineSpectrum, dwell_id: int, label: str, site) -> list[tuple[str, object, str]]:
    m = spec.power.size
    corr = spec.correction_kms or 0.0
    t0 = dt.datetime.fromtimestamp(spec.t_start, dt.timezone.utc)
    cards = [
        ("CTYPE1", "FREQ", "frequency axis"),
        ("CUNIT1", "Hz", ""),
        ("CRPIX1", m // 2 + 1, "the LO's channel"),
        ("CRVAL1", float(spec.freq_hz[m // 2]), f"[Hz] {spec.specsys} frequency at CRPIX1"),
        ("CDELT1", float(spec.channel_hz / (1.0 + corr / C_KMS)), f"[Hz] channel width in {spec.specsys}"),
        ("RESTFRQ", float(spec.rest_hz), "[Hz] line rest frequency (HI)"),
        ("SPECSYS", spec.specsys, "frame of the frequency axis"),
        ("SSYSOBS", "TOPOCENT", "frame in which the channels were evenly spaced"),
        ("VELOSYS", float(-corr * 1000.0), "[m/s] observer rel. SPECSYS, receding +"),
        ("VELREF", 257 if spec.correction_kms is not None else 259, "AIPS: LSR radio (257), topocentric (259)"),
        ("LOFREQ", float(spec.lo_hz), "[Hz] tuned (topocentric) centre frequency"),
        ("DATE-OBS", t0.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3], "UTC start of the dwell"),
        ("TIMESYS", "UTC", ""),
        ("MJD-OBS", spec.t_start / 86400.0 + 40587.0, "MJD (UTC) of the dwell's start"),
        ("EXPOSURE", float(spec.t_end - spec.t_start), "[s] the dwell"),
        ("OBSGEO-B", float(site.lat_deg), "[deg] site latitude"),
        ("OBSGEO-L", float(site.lon_deg), "[deg] site longitude"),
        ("OBSGEO-H", float(site.height_m), "[m] site height"),
        ("TELESCOP", str(site.name), "site"),
        ("ORIGIN", "beamlock sdr_svc", ""),
        ("DWELLID", int(dwell_id), "the dwell's id"),
        ("LABEL", str(label), "what the dwell was for: scan, aim, park"),
        ("NSEGMENT", int(spec.segments), "FFT segments averaged"),
        ("SNR", float(spec.snr_linear), "the line's SNR (linear)"),
        ("SNRDB", float(spec.snr_db), "[dB] the line's SNR"),
        ("NLINECH", int(spec.line.sum()), "channels of the line window"),
    ]
    p = spec.pointing
    if p is not None:
        cards += [("RADESYS", "ICRS", ""), ("AZ", p.az_deg, "[deg] azimuth pointed at"),
                  ("EL", p.el_deg, "[deg] elevation pointed at"), ("RA", p.ra_deg, "[deg] ICRS RA pointed at"),
                  ("DEC", p.dec_deg, "[deg] ICRS Dec pointed at")]
        if p.measured is not None:
            cards += [("MOUNTX", p.measured[0], "[deg] mount X, measured"), ("MOUNTY", p.measured[1], "[deg] mount Y, measured")]
        if p.commanded is not None:
            cards += [("CMDX", p.commanded[0], "[deg] mount X, commanded"), ("CMDY", p.commanded[1], "[deg] mount Y, commanded")]
    return cards


def write_spectrum(directory: str | Path, spec: LineSpectrum, dwell_id: int, label: str, site) -> Path:
    """Write one dwell's FITS file; a reader never sees a half-written one (a temporary, then rename)."""
    from astropy.io import fits

    cards = header_cards(spec, dwell_id, label, site)
    primary = fits.PrimaryHDU(spec.power.astype(np.float32))
    line = fits.ImageHDU(spec.line_to_noise.astype(np.float32), name="LINE")
    for hdu in (primary, line):
        for key, value, comment in cards:
            hdu.header[key] = (value, comment)
    line.header["BUNIT"] = ("Tsys", "line over the fitted baseline, minus one")
    path = Path(directory) / file_name(spec, dwell_id)
    return replace_atomically(path, lambda tmp: fits.HDUList([primary, line]).writeto(tmp, overwrite=True))
