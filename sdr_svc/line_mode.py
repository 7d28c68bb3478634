"""The SDR service's hydrogen-line mode ([receiver] mode = "hi"): a dwell's LSRK spectrum and the
line's SNR (sdr_svc/spectrum.py), and its FITS file when [receiver] spectra_dir is set."""

from __future__ import annotations

from pathlib import Path

from sdr_svc.fits_writer import write_spectrum
from sdr_svc.spectrum import LineReceiver, LineSpectrum


class LineMode:
    def __init__(self, config):
        self.site = config.site
        self.receiver = LineReceiver(config.receiver, config.site)
        self.spectra_dir = Path(config.receiver.spectra_dir) if config.receiver.spectra_dir else None
        if self.spectra_dir is not None:
            try:
                self.spectra_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ValueError(f"[receiver] spectra_dir {str(self.spectra_dir)!r}: cannot create it: "
                                 f"{exc.strerror or exc}") from None
        self.written = 0

    def __call__(self, cap, req, dwell_id: int) -> LineSpectrum:
        """The dwell's spectrum; raises ValueError (the dwell is refused) when it cannot be
        measured or, asked to keep it, cannot be written."""
        spec = self.receiver(cap.iq, cap.t_start, cap.t_end, cap.sample_rate_hz, req)
        if self.spectra_dir is not None:
            try:
                write_spectrum(self.spectra_dir, spec, dwell_id, getattr(req, "label", ""), self.site)
            except OSError as exc:
                raise ValueError(f"FITS spectrum not written to {self.spectra_dir}: {exc.strerror or exc}") from None
            self.written += 1
        return spec

    def reset(self) -> None:
        self.receiver.reset()

    def state(self) -> dict:
        return {"mode": "hi", "spectra_dir": str(self.spectra_dir or ""), "spectra_written": self.written}
