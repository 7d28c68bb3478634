"""`beamlock viewer`: the page for a stack running elsewhere, and a clear error without one."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import urllib.request

import pytest

from conftest import ROOT, SITE, wait_until
from services.launcher import free_port

pytestmark = pytest.mark.e2e  # the CLI as a process, with a router


def test_viewer_without_a_router_says_so(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = subprocess.run([sys.executable, "-m", "beamlock", "viewer", "--connect", endpoint], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"no router at {endpoint}" in r.stderr and "Traceback" not in r.stderr


def test_viewer_connects_serves_its_page_and_stops_cleanly(bench):
    endpoint = bench.router()
    port = free_port()
    proc = bench.spawn("viewer-cli", [sys.executable, "-m", "beamlock", "viewer", "--connect", endpoint, "--site",
                                      SITE, "--port", str(port), "--rate", "1"])
    bench.wait_alive("viewer", proc=proc)
    url = wait_until(lambda: re.search(r"viewer on (http://127\.0\.0\.1:\d+/)", proc.output()), 30,
                     "the viewer's address").group(1)
    assert url == f"http://127.0.0.1:{port}/"
    page = urllib.request.urlopen(url, timeout=10).read().decode(errors="replace")
    # One self-contained page: no address outside it but the SVG namespace's.
    assert "<html" in page.lower() and not re.findall(r"https?://(?!www\.w3\.org/)", page)
    assert proc.stop(signal.SIGINT) == 0, proc.output()


def test_viewer_with_a_bad_targets_file_says_which_and_why(bench, tmp_path):
    endpoint = bench.router()
    bad = tmp_path / "targets.toml"
    bad.write_text('[targets."Nowhere"]\nkind = "comet"\n')
    r = subprocess.run([sys.executable, "-m", "beamlock", "viewer", "--connect", endpoint, "--site", SITE,
                        "--port", str(free_port()), "--targets", str(bad)], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "targets.Nowhere" in r.stderr and "comet" in r.stderr
    assert "Traceback" not in r.stderr
