"""The viewer in a real browser: the stack and the viewer as processes on a real router, the
page opened in Debian's headless Chromium driven by playwright (no browser download).

The page is watched the way an operator would: the 3D canvas must render the scene and
the SNR map's colours and change as the dish moves, the readouts must run, and the
buttons must reach the agent and the mount (seen on the bus, not only on the page).
"""

from __future__ import annotations

import io
import os
import re
import shutil
import sys
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
from conftest import SITE, Bench, Collector, scenario_file, wait_until

from services.launcher import STACK
from shared.protocol.keys import Keys
from trainer_svc.registry import MODELS
from viewer_svc.geometry import ColourScale

pytestmark = pytest.mark.e2e

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
ARTIFACTS = os.environ.get("BEAMLOCK_ARTIFACTS")  # where to keep the screenshot (default: the test's tmp_path)
SPEED = "40"  # sim seconds per wall second: a step every ~0.35 s, the session outlasts the module
# The dish slews at 5 deg/s an axis (the xy-leo servo; a step's moves are paper-timed all the same):
# at the paper's 0.1 deg/s each session's acquisition slew from stow, and the stow, took 10-20 s of
# the wall clock, and nothing here is about how fast the dish slews.
FAST_SLEWS = {"mount": {"rate_x_deg_s": 5.0, "rate_y_deg_s": 5.0}, "sim": {"servo": "xy-leo"}}


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    # M33 from just after it rises until it is high: the whole window is a track.
    path = str(scenario_file(tmp, scenario={"start": "2025-08-21T22:20:00+07:00",
                                            "end": "2025-08-22T00:00:00+07:00"}, **FAST_SLEWS))
    b = Bench(tmp)
    b.router()
    b.service("sim", "--scenario", path, "--speed", SPEED, "--config", path)
    for name in ("mount", "sdr", "ephemeris", "agent"):
        b.service(name, "--config", path)
    # The registry (with the shipped rl) and one training worker, for the page's Training folder.
    models = tmp / "models"
    shutil.copytree(MODELS / "rl", models / "rl")
    b.service("trainer", "--models", str(models))
    b.spawn("worker", [sys.executable, "-m", "trainer_svc.worker", "--connect", b.endpoint, "--site", SITE,
                       "--instance", "page-worker", "--runs", str(tmp / "runs")])
    b.service("viewer", "--config", path, "--scenario", path, "--http-port", "0", "--rate", "2")
    session = b.client()
    from services.bus import Bus

    bus = Bus(session, Keys(SITE), "cli", "viewer-test")
    state = bus.request(Keys(SITE).state("viewer"), timeout=10.0)
    yield b, session, state.state["url"]
    bus.close()
    b.close()


@pytest.fixture(scope="module")
def page(stack):
    from playwright.sync_api import sync_playwright

    assert shutil.which(CHROMIUM) or Path(CHROMIUM).exists(), \
        "Debian's chromium is missing: `make test` installs it (apt-get install chromium)"
    _, _, url = stack
    requests: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        pg = browser.new_page(viewport={"width": 1400, "height": 900})
        pg.on("request", lambda r: requests.append(r.url))
        pg.goto(url + "?fixedDpr=1")
        pg.get_by_role("button", name="Start").wait_for(timeout=30_000)
        # Chromium's software WebGL makes the page show a notification; close it.
        note = pg.get_by_text("Software WebGL rendering detected")
        try:
            note.wait_for(timeout=5_000)
            pg.locator(".mantine-Notification-closeButton").first.click()
        except Exception:
            pass
        pg.requests = requests
        yield pg
        browser.close()


def canvas(pg) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(io.BytesIO(pg.locator("canvas").first.screenshot()))[..., :3].astype(int)


def snr_colour_pixels(img: np.ndarray) -> int:
    """Pixels coloured like the upper half of the SNR colour map (the map's green to yellow)."""
    lut = ColourScale().colours(np.linspace(15.0, 30.0, 32)).astype(int)
    flat = img.reshape(-1, 3)
    flat = flat[(flat.max(axis=1) - flat.min(axis=1)) > 60]  # not the greys of ground, dish and labels
    if flat.size == 0:
        return 0
    d = np.abs(flat[:, None, :] - lut[None, :, :]).sum(axis=2).min(axis=1)
    return int((d < 40).sum())


def readout(pg, label: str) -> str:
    text = pg.locator("table").first.inner_text()
    m = re.search(rf"^{re.escape(label)}\s+(.+)$", text, re.M)
    assert m, f"no {label!r} readout in {text!r}"
    return m.group(1).strip()


def notice(pg) -> str:
    return pg.locator("p", has_text=re.compile(r"^(OK|REJECTED) ")).first.inner_text()


def click_start_and_wait_for_track(pg, agent_status, target="M33"):
    pg.get_by_role("button", name="Start").click()
    return agent_status.wait_for(lambda m: m.TYPE == "agent.status" and m.phase == "TRACK"
                                 and m.target.get("name") == target and m.session_id.startswith("viewer-"),
                                 60, f"a viewer session tracking {target}")


def test_start_renders_the_scene_and_the_snr_map_and_the_readouts_run(stack, page, tmp_path):
    b, session, url = stack
    before = canvas(page)
    assert before.std() > 20, "the 3D canvas is blank"
    status = Collector(session, Keys(SITE).tm("agent", "status"))
    try:
        tracking = click_start_and_wait_for_track(page, status)
    finally:
        status.close()
    wait_until(lambda: readout(page, "agent").startswith("TRACK"), 20, "the agent readout to say TRACK")
    wait_until(lambda: "OK" in notice(page) and tracking.session_id in notice(page), 20, "the start notice")
    wait_until(lambda: snr_colour_pixels(canvas(page)) > snr_colour_pixels(before) + 20, 30,
               "the SNR map's colours on the canvas")
    t1, x1 = readout(page, "time"), readout(page, "X / Y")
    shot1 = canvas(page)
    wait_until(lambda: readout(page, "time") != t1 and readout(page, "X / Y") != x1, 20, "the readouts to change")
    wait_until(lambda: np.abs(canvas(page) - shot1).mean() > 0.05, 20, "the scene to change as the dish moves")
    assert readout(page, "SNR").endswith("dB") and readout(page, "pointing error").endswith("°")
    shots = Path(ARTIFACTS) if ARTIFACTS else tmp_path
    shots.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(shots / "viewer-track.png"))
    assert (shots / "viewer-track.png").stat().st_size > 20_000


def test_every_service_is_listed_alive(page):
    for svc in STACK:  # the services the page lists (viewer_svc/panel.py)
        page.locator("li", has_text=re.compile(rf"^{svc}: alive \(")).first.wait_for(timeout=5_000)


def test_stop_in_the_browser_stops_the_agent(stack, page):
    b, session, url = stack
    status = Collector(session, Keys(SITE).tm("agent", "status"))
    try:
        if not readout(page, "agent").startswith("TRACK"):
            click_start_and_wait_for_track(page, status)
        sid = re.search(r"session (\S+?)[;)]", notice(page))
        page.get_by_role("button", name="Stop").click()
        stopped = status.wait_for(lambda m: m.phase == "STOPPED", 30, "the agent's session to stop")
        assert sid is None or stopped.session_id == sid.group(1)
    finally:
        status.close()
    wait_until(lambda: readout(page, "agent").startswith("STOPPED"), 20, "the agent readout to say STOPPED")
    wait_until(lambda: notice(page).startswith("OK stop"), 10, "the stop notice")


def test_stow_moves_the_dish_to_stow(stack, page):
    b, session, url = stack
    mount = Collector(session, Keys(SITE).tm("mount", "state"))
    try:
        page.get_by_role("button", name="Stow").click()
        stowed = mount.wait_for(lambda m: m.state == "STOWED", 60, "the mount to reach stow")
    finally:
        mount.close()
    assert abs(stowed.measured_x_deg) < 0.05 and abs(stowed.measured_y_deg) < 0.05  # stow is the zenith here
    wait_until(lambda: readout(page, "mount").startswith("STOWED"), 20, "the mount readout to say STOWED")


def test_choosing_another_target_starts_tracking_it(stack, page):
    b, session, url = stack
    status = Collector(session, Keys(SITE).tm("agent", "status"))
    steps = Collector(session, Keys(SITE).tm("agent", "step"))
    try:
        page.get_by_role("combobox", name="Target").click()
        page.get_by_role("option", name="Cyg A").click()
        st = status.wait_for(lambda m: m.target.get("name") == "Cyg A" and m.phase in ("ACQUIRE", "TRACK"), 60,
                             "a session on Cyg A")
        step = steps.wait_for(lambda m: m.session_id == st.session_id and m.phase == "TRACK", 60,
                              "a tracking step on Cyg A")
    finally:
        status.close()
        steps.close()
    assert step.error_deg is not None and step.error_deg < 0.5
    wait_until(lambda: readout(page, "target") == "Cyg A", 20, "the target readout to say Cyg A")


def test_a_satellite_from_the_targets_file_is_tracked(stack, page):
    b, session, url = stack
    steps = Collector(session, Keys(SITE).tm("agent", "step"))
    try:
        page.get_by_role("combobox", name="Target").click()
        page.get_by_role("option", name="GEO 119.5E").click()
        step = steps.wait_for(lambda m: m.session_id.startswith("viewer-GEO") and m.phase == "TRACK", 90,
                              "a tracking step on the TLE target")
    finally:
        steps.close()
    assert step.error_deg is not None and step.error_deg < 0.5
    wait_until(lambda: readout(page, "target") == "GEO 119.5E", 20, "the target readout to name the satellite")


def test_nothing_on_the_page_came_from_the_internet(stack, page):
    _, _, url = stack
    origin = urlparse(url).netloc
    assert page.requests, "no requests were recorded"
    outside = [u for u in page.requests if urlparse(u).scheme in ("http", "https", "ws", "wss")
               and urlparse(u).netloc != origin]
    assert not outside, outside


def test_a_refused_start_is_reported_with_the_stacks_reason(stack, tmp_path):
    """The viewer's Start runs the CLI's checks: a scenario the stack was not started with is refused."""
    from services.bus import Bus
    from shared.scenario import load_scenario
    from viewer_svc.control import Controller

    b, session, url = stack
    other = load_scenario(scenario_file(tmp_path, site={"elevation_limit_deg": 5.0}, **FAST_SLEWS))
    seen = []
    bus = Bus(session, Keys(SITE), "viewer", "refusal-test")
    ctl = Controller(bus, other, lambda text, ok: seen.append((text, ok)))
    try:
        before = ctl.agent_phase()
        ctl.start("M33", "fit")
        wait_until(lambda: seen, 30, "the start's outcome")
        after = ctl.agent_phase()
    finally:
        ctl.close()
        bus.close()
    text, ok = seen[0]
    assert not ok and text.startswith("start rejected") and "elevation_limit_deg" in text
    assert after == before  # the refused start left the running session (chosen above) alone
    assert before[1] in ("ACQUIRE", "TRACK")


def _image(pg, locator) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(io.BytesIO(locator.screenshot()))[..., :3].astype(int)


def _largest_image(pg):
    """The SNR map: the page's largest <img> (the colour bar is the other)."""
    imgs = pg.locator("img")
    sizes = [(imgs.nth(i).bounding_box() or {"width": 0, "height": 0}) for i in range(imgs.count())]
    areas = [b["width"] * b["height"] for b in sizes]
    return imgs.nth(int(np.argmax(areas)))


def _coloured(img: np.ndarray) -> int:
    """Pixels of strong colour (the map's viridis, the curve's green): not the greys and whites."""
    flat = img.reshape(-1, 3)
    return int(((flat.max(axis=1) - flat.min(axis=1)) > 60).sum())


def test_the_snr_map_image_a_learning_curve_and_a_model_put_on_the_session(stack, page):
    from services import training
    from services.bus import Bus
    from shared.protocol.messages import TrainJob

    b, session, url = stack
    bus = Bus(session, Keys(SITE), "cli", "page-training-test")
    # A job on the worker, for its learning curve on the page and its model in the dropdown: it trains
    # while the session below starts and draws its SNR map.  One rollout of rl, evaluated twice: a curve
    # of two points (4096 steps, evaluated every 2048, were the same rollout evaluated four times).
    wait_until(lambda: [w.worker for w in training.workers(bus, 0.5)] == ["page-worker"], 60, "the worker")
    job_id, _ = training.submit(bus, TrainJob(policy="rl", timesteps=8192, eval_every=4096, name="page-rl"))
    # The SNR map as an image: drawn from the session's dwells once it tracks (the start shows axes only).
    status = Collector(session, Keys(SITE).tm("agent", "status"))
    try:
        page.get_by_role("combobox", name="Policy").click()
        page.get_by_role("option", name="rl", exact=True).click()
        page.get_by_role("button", name="Start").click()
        status.wait_for(lambda m: m.phase == "TRACK" and m.policy == "rl" and m.session_id.startswith("viewer-"), 60,
                        "a viewer session tracking with rl")
    finally:
        status.close()
    page.get_by_text("SNR over the X-Y offsets from the target").first.wait_for(timeout=10_000)
    wait_until(lambda: _coloured(_image(page, _largest_image(page))) > 5_000, 30, "the SNR map image's colours")
    # The job's learning curve on the page, and its model in the dropdown.
    end = training.follow_job(bus, job_id, timeout_s=180)
    assert end.state == "done", end
    page.get_by_text(f"job {job_id}", exact=False).first.wait_for(timeout=20_000)
    curve = page.locator(".uplot", has=page.locator(".u-title", has_text="learning curve: held-out MAE (deg)"))
    wait_until(lambda: _coloured(_image(page, curve.locator("canvas").first)) > 50, 20, "the learning curve drawn")
    page.get_by_text("training steps").first.wait_for(timeout=5_000)  # its x axis, labelled
    page.get_by_role("combobox", name="Model").click()
    page.get_by_role("option", name="page-rl").click()
    page.get_by_role("button", name="Use model").click()
    wait_until(lambda: notice(page).startswith("OK use model"), 60, "the use-model notice")
    assert bus.request(Keys(SITE).state("agent")).state["model"] == "registry:page-rl"
    bus.close()
