"""``biomow web``: the page in a real browser (Debian's Chromium, driven by Playwright) against the real services."""

from __future__ import annotations

import math
import os
import shutil
import threading
import time

import pytest
import warnings

with warnings.catch_warnings():  # Starlette ≥ 1.x prefers httpx2; httpx still drives its TestClient
    warnings.simplefilter("ignore")

from services.tools.web.options import options_of, parse_args
from services.tools.web.server import WebServer
from shared.codec import encode
from shared.messages import FrameRef
from tests.harness import Upstream

from tests.web_rig import KEYS, frame, blade, density, feed, pose  # noqa: F401, F811 (fixtures: density; served needs density)


# -- the page in a real browser -----------------------------------------------------------------
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture
def browser(tmp_path):
    """Debian's Chromium driven by Playwright (no browser download); never silently skipped."""
    if os.environ.get("BIOMOW_NO_BROWSER") == "1":
        pytest.skip("BIOMOW_NO_BROWSER=1")
    if not shutil.which(CHROMIUM):
        pytest.fail(f"{CHROMIUM} is missing: apt-get install chromium (or set BIOMOW_NO_BROWSER=1 to skip the browser test)")
    from playwright.sync_api import sync_playwright

    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True, viewport={"width": 1100, "height": 820},
        )
        try:
            yield context
        finally:
            context.close()


class DecisionPump:
    """Publishes mow-stage decisions whose ρ swings around τ = 1, so the blade turns on and off."""

    def __init__(self, upstream: Upstream, period_s: float = 0.05) -> None:
        from shared.messages import Decision

        self._pub = upstream.session.declare_publisher(KEYS.decision)
        self._make = Decision
        self.action: str | None = None  # None: follow the swing
        self._stop = threading.Event()
        self._seq = 0
        self._period = period_s
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            rho = 1.0 + 0.6 * math.sin(self._seq / 8)
            action = self.action or ("mow" if rho > 1.0 else "spare")
            ref = FrameRef(robot_id="mower", camera_id="front", seq=self._seq, capture_ns=time.time_ns(), capture_mono_ns=time.monotonic_ns())
            self._seq += 1
            self._pub.put(encode(self._make(frame=ref, stage="mow", density=rho, tau=1.0, action=action, reason=f"ρ {'>' if action == 'mow' else '≤'} τ")))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)


def test_page_in_chromium_against_real_services(router, bus, client, density, browser, tmp_path):
    from services.actuator.relays import SimRelaySettings
    from services.actuator.service import main as actuator_main
    from services.actuator.settings import ActuatorSettings
    from services.camera.service import main as camera_main
    from services.camera.settings import CameraSettings
    from shared.blade_rule import SafetySettings
    from tests.harness import ServiceThread

    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=8)).start()
    upstream = Upstream(client, services=("embedder",))  # the embedder's pulse; the real density beats itself
    actuator = ServiceThread(actuator_main, ActuatorSettings(
        bus=bus, relay=SimRelaySettings(), safety=SafetySettings(heartbeat_timeout_s=1.0, min_off_s=0.0))).start()
    options = options_of(parse_args(["--port", "0", "--connect", bus.connect[0], "--stale-s", "1.0", "--update-hz", "8", "--patrol-n", "12"]))
    pump = None
    try:
        with WebServer(options) as web:
            page = browser.new_page()
            dialogs: list[str] = []
            page.on("dialog", lambda d: (dialogs.append(d.message), d.accept()))
            page.goto(web.url)

            # watching needs no login on loopback; the controls do: the one-time link sets the cookie
            page.wait_for_selector("#control-msg[data-login=false]", timeout=10_000)
            assert page.is_disabled("#end-patrol") and "login link" in page.text_content("#control-msg")
            page.goto(web.login_link)
            page.wait_for_selector("#control-msg[data-login=true]", timeout=10_000)
            assert page.url == web.url and page.context.cookies()[0]["httpOnly"]

            # frames that change
            page.wait_for_function("document.getElementById('frame').dataset.seq !== undefined", timeout=10_000)
            first = page.get_attribute("#frame", "data-seq")
            page.wait_for_function(f"document.getElementById('frame').dataset.seq !== '{first}'", timeout=10_000)
            assert page.evaluate("document.getElementById('frame').naturalWidth") > 0
            for service in ("camera", "density", "actuator", "embedder"):
                page.wait_for_selector(f"tr[data-service={service}][data-status=ok]", timeout=10_000)
            # the camera's sim source publishes the robot's pose; no view placed yet: no map, and the note says why
            page.wait_for_function("document.getElementById('map').dataset.pose === 'live'", timeout=10_000)
            assert page.is_hidden("#map") and "Poses are on the bus" in page.text_content("#map-none")

            # end patrol: refused while the bank is too small, the reason on the page; then the stage switches
            feed(client, 3)
            page.wait_for_function("document.getElementById('stage').textContent.startsWith('patrol 3/12')", timeout=10_000)
            page.click("#end-patrol")
            page.wait_for_function("document.getElementById('control-msg').textContent.includes('refused')", timeout=10_000)
            feed(client, 9, start=3, pause_s=0.05)
            page.click("#end-patrol")
            page.wait_for_function("document.getElementById('control-msg').textContent.includes('mowing')", timeout=10_000)
            page.wait_for_selector("#stage[data-stage=mow]", timeout=10_000)
            page.wait_for_selector("#end-patrol:disabled", timeout=5_000)  # mowing: no patrol left to end (issue 35)
            assert "mowing already" in page.get_attribute("#end-patrol", "title")
            assert not page.is_disabled("#reset")

            # the place map: the density placed its views at the camera's poses, the robot drawn on it
            feed(client, 16, start=12, pause_s=0.08)
            page.wait_for_function("Number(document.getElementById('map').dataset.places) > 1", timeout=10_000)
            page.wait_for_selector("#map", state="visible", timeout=10_000)
            assert page.is_hidden("#map-none") and page.get_attribute("#map", "data-pose") == "live"
            assert "places of 0.5 m" in page.text_content("#map-status") and "robot at" in page.text_content("#map-status")
            assert "all spared" in page.text_content("#map-legend")
            page.select_option("#map-mode", "days")
            page.wait_for_function("document.getElementById('map-legend').textContent.includes('just mown')", timeout=5_000)
            page.select_option("#map-mode", "sigma")
            page.wait_for_function("!document.getElementById('map-legend').textContent.includes('just mown')", timeout=5_000)
            page.select_option("#map-mode", "spared")

            # the τ share: a bad one refused with the reason, a good one round-trips to the density and back
            page.fill("#share", "0")
            page.click("#apply-share")
            page.wait_for_function("document.getElementById('control-msg').textContent.includes('between 0 and 1')", timeout=10_000)
            assert "refused" in page.text_content("#control-msg")
            page.fill("#share", "30")
            page.click("#apply-share")
            page.wait_for_function("document.getElementById('control-msg').textContent.includes('spare share 0.3')", timeout=10_000)
            page.wait_for_function("document.getElementById('share-now').textContent.includes('30 %')", timeout=10_000)
            assert "spare-share" in page.text_content("#tau-rule") and "30 %" in page.text_content("#tau-share-now")

            # the blade flips when decisions do
            pump = DecisionPump(upstream)
            page.wait_for_function("document.getElementById('blade').textContent === 'ON'", timeout=10_000)
            page.wait_for_function("document.getElementById('blade').textContent === 'OFF'", timeout=10_000)
            page.wait_for_function("document.getElementById('blade').textContent === 'ON'", timeout=10_000)
            # BIOMOW_WEB_SCREENSHOT=docs/web.png refreshes the docs' picture
            page.screenshot(path=os.environ.get("BIOMOW_WEB_SCREENSHOT", str(tmp_path / "web.png")), full_page=True)

            # a phone's width: nothing wider than the screen
            page.set_viewport_size({"width": 390, "height": 844})
            assert page.evaluate("document.documentElement.scrollWidth") <= 390

            # a silent service turns red within its timeout; a stopped one is gone
            upstream.beating["embedder"] = False
            t0 = time.monotonic()
            page.wait_for_selector("tr[data-service=embedder].bad", timeout=10_000)
            assert time.monotonic() - t0 < options.stale_s + 2.0
            page.wait_for_function("document.getElementById('blade').textContent === 'OFF'", timeout=10_000)
            camera.shutdown()
            page.wait_for_selector("tr[data-service=camera][data-status=gone]", timeout=10_000)
            page.wait_for_selector("#frame.stale", timeout=10_000)
            assert page.get_attribute("#frame-status", "textContent") is None or page.text_content("#frame-status") == "stale"

            # reset asks first
            page.click("#reset")
            page.wait_for_function("document.getElementById('control-msg').textContent.includes('new patrol')", timeout=10_000)
            assert dialogs and "Reset" in dialogs[0]
            page.wait_for_selector("#stage[data-stage=patrol]", timeout=10_000)
            # a new patrol has no places, and the camera (the pose's source) is gone
            page.wait_for_selector("#map", state="hidden", timeout=10_000)
            # the note follows the pose's age, not the reset: on a loaded machine it can lag the map by a refresh
            page.wait_for_function("document.getElementById('map-none').textContent.includes('No poses on the bus')",
                                   timeout=10_000)
            assert "No poses on the bus" in page.text_content("#map-none")
    finally:
        if pump is not None:
            pump.close()
        if camera.alive:
            camera.shutdown()
        actuator.shutdown()
        upstream.close()


def test_the_rarity_map_over_the_frame_it_is_of_in_chromium(router, bus, client, browser):
    """A RarityMap on the bus is drawn over its own frame, spared cells outlined in the spare colour; the toggle
    hides it (the newest frame again), a bad map is counted, and a map of a frame the page lacks is said to lag."""
    import numpy as np

    from shared.palette import SPARE
    from tests.harness import wait_until
    from tests.jpegs import encode as jpeg
    from tests.test_web import GRID
    from tests.web_rig import rarity_map

    frames, maps = client.declare_publisher(KEYS.frame), client.declare_publisher(KEYS.rarity)
    options = options_of(parse_args(["--port", "0", "--connect", bus.connect[0], "--stale-s", "60", "--update-hz", "10"]))
    attr = "document.getElementById('{}').dataset.seq === '{}'".format
    with WebServer(options) as web:
        page = browser.new_page()
        page.goto(web.url)
        wait_until(lambda: frames.matching_status.matching and maps.matching_status.matching, what="the web's subscribers")
        for seq, grey in ((1, 90), (2, 160)):  # 16:9 views, as the framebox: the image fills it
            frames.put(frame(seq, jpeg(np.full((90, 160, 3), grey, np.uint8))))
            wait_until(lambda: (web.state.frame() or (None,))[0] == seq, what=f"frame {seq}")
        page.wait_for_function(attr("frame", 2), timeout=10_000)
        assert "no rarity map yet" in page.text_content("#rarity-status") and page.is_checked("#rarity-on")

        maps.put(rarity_map(1, GRID))  # frame 1's map, a frame behind the camera
        page.wait_for_function(attr("rarity", 1), timeout=10_000)
        assert page.get_attribute("#frame", "data-seq") == "1", "the frame the map is of is shown under it"
        assert "4 of 8 cells spared" in page.text_content("#rarity-status")
        page.wait_for_function("document.getElementById('frame-status').textContent === 'live · newest #2'", timeout=5_000)
        pixels = page.evaluate("""(hex) => {
            const c = document.getElementById('rarity'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            const [r, g, b] = [1, 3, 5].map(i => parseInt(hex.slice(i, i + 2), 16));
            let spare = 0;
            for (let i = 0; i < d.length; i += 4) if (d[i] === r && d[i + 1] === g && d[i + 2] === b && d[i + 3] === 255) spare++;
            const at = (x, y) => d[(Math.floor(y * c.height) * c.width + Math.floor(x * c.width)) * 4 + 3];
            return { spare, rare: at(1 / 8, 1 / 4), common: at(3 / 8, 3 / 4) };
        }""", SPARE)
        assert pixels["spare"] > 50, "the spared cells' outline, in the palette's spare green"
        assert pixels["rare"] > 2 * pixels["common"] > 0, "the rarest cell (ρ = τ/20) is drawn stronger than the commonest (20 τ)"

        page.uncheck("#rarity-on")
        page.wait_for_function(attr("frame", 2), timeout=10_000)
        assert page.is_hidden("#rarity") and page.text_content("#rarity-status") == ""
        page.check("#rarity-on")
        page.wait_for_function(attr("rarity", 1), timeout=10_000)

        maps.put(b"\x93not a rarity map")
        wait_until(lambda: web.state.snapshot()["bus"]["rejected"] == 1, what="the bad map counted")
        maps.put(rarity_map(99, GRID))  # its frame never reached the page
        page.wait_for_function("document.getElementById('rarity-status').textContent.includes('map of frame #99')", timeout=10_000)
        page.wait_for_function(attr("frame", 2), timeout=10_000)
        assert page.get_attribute("#rarity", "data-seq") == "", "not drawn over another frame"
