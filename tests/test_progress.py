"""Progress on a terminal is a bar; in a file or a pipe it is a line a tenth (bench's bar wrote an update per
run into a log before)."""

from __future__ import annotations

import io

from beamlock.progress import progress_bar


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_in_a_file_is_a_line_a_tenth_and_one_at_the_end():
    out = io.StringIO()
    bar = progress_bar(54, "bench", "run", out=out)
    for _ in range(54):
        bar.update()
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10 and "\r" not in out.getvalue(), lines
    assert lines[0].startswith("bench: 6/54 runs (11 %)") and lines[-1].startswith("bench: 54/54 runs (100 %)")


def test_progress_on_a_terminal_is_tqdms_bar_and_nothing_when_disabled():
    tty = _Tty()
    bar = progress_bar(3, "bench", "run", out=tty)
    bar.update(3)
    bar.close()
    assert "\r" in tty.getvalue() and "3/3" in tty.getvalue()
    quiet = io.StringIO()
    bar = progress_bar(3, "bench", "run", enabled=False, out=quiet)
    bar.update(3)
    bar.close()
    assert quiet.getvalue() == ""
