"""A progress bar on a terminal; on anything else (a log file, a pipe, CI) a plain line every tenth
of the work and at the end, instead of a carriage-return update per step piling up in the file."""

from __future__ import annotations

import sys
import time


class _Lines:
    """update()/close() as tqdm's, writing `<desc>: n/total unit (p %), elapsed` at each tenth."""

    def __init__(self, total: int, desc: str, unit: str, out, clock=time.monotonic):
        self.total, self.desc, self.unit, self.out, self.clock = max(int(total), 0), desc, unit, out, clock
        self.n, self.t0, self._tenth = 0, clock(), 0

    def update(self, n: int = 1) -> None:
        self.n += n
        tenth = 10 * self.n // self.total if self.total else 10
        if tenth > self._tenth and self.n < self.total:
            self._tenth = tenth
            self._line()

    def _line(self) -> None:
        pct = 100 * self.n // self.total if self.total else 100
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}s ({pct} %), {self.clock() - self.t0:.0f} s",
              file=self.out, flush=True)

    def close(self) -> None:
        self._line()


def progress_bar(total: int, desc: str, unit: str, enabled: bool = True, out=None):
    """tqdm where `out` (default stderr) is a terminal; plain lines elsewhere; nothing when not enabled."""
    out = out if out is not None else sys.stderr
    if enabled and not (hasattr(out, "isatty") and out.isatty()):
        return _Lines(total, desc, unit, out)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, file=out)
