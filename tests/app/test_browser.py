"""End to end in a real headless Chromium, as a new user meets the viewer: the app on a
small built-in scene and on a real recording, driven through its GUI and keyboard,
checked through what the browser draws (page screenshots) and what it reports back (its
camera)."""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from app.config import AppConfig
from app.server import build_app, runner_factory
from gs4.slam.config import load_system_config

pytestmark = pytest.mark.browser

CHROMIUM = next((p for p in ("/usr/lib/chromium/chromium", "/usr/bin/chromium") if Path(p).is_file()), None)
# The flags that render viser's splats in software (SwiftShader WebGL).
FLAGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--no-first-run",
]
VIEWPORT = {"width": 1024, "height": 640}
TIMEOUT = 40.0
#: After Play, the map must cover MIN_COVERAGE of the 3D view (beside the panel) within
#: PLAY_S (the issue's figures), and reach FRAMED_COVERAGE in that time: viser's default
#: camera got the ICL walk to 15 % only as the map grew over the whole sequence, the
#: viewer's own framing gets the map past 35 % within seconds.
MIN_COVERAGE, FRAMED_COVERAGE, PLAY_S = 0.15, 0.35, 30.0
#: The layers hidden while the map's coverage is measured (what is left is splats).
NOT_THE_MAP = ("Keyframes", "Current camera", "Estimated trajectory", "Reference trajectory", "Ground grid")

needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium)")


def wait(cond, timeout: float = TIMEOUT, what: str = "condition", every: float = 0.2):
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


@pytest.fixture
def browser():
    """A fresh Chromium per test (a page left from an earlier test keeps its WebGL context
    and can starve the next page's)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


class Gate:
    """Holds the runner factory at one start-up step until released (so that a test sees
    the status while that step runs)."""

    def __init__(self, factory, step: str) -> None:
        self._factory, self._step = factory, step
        self.reached, self.release = threading.Event(), threading.Event()

    def __call__(self, spec, progress):
        gate = self

        class Held:
            def step(self, name: str) -> None:
                progress.step(name)
                if name == gate._step:
                    gate.reached.set()
                    gate.release.wait(120)

            def opened(self, sequence) -> None:
                progress.opened(sequence)

        return self._factory(spec, Held())


def make_app(tmp_path: Path, data: str, config_yaml: str, size: tuple[int, int], gate_step: str | None = None):
    cfg = tmp_path / "app_test.yaml"
    cfg.write_text(config_yaml)
    system_config = load_system_config(str(cfg), {"data.width": size[0], "data.height": size[1]})
    factory = runner_factory(system_config, *size)
    gate = Gate(factory, gate_step) if gate_step else None
    app = build_app(AppConfig(port=0, data=data), gate or factory, out_dir=tmp_path / "out")
    return app, gate


def screenshot(page) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"), dtype=np.int16)


def view_box(page) -> dict:
    """Where the 3D view is on the page: the largest canvas (the plots are canvases too;
    the control panel is docked beside the view)."""
    boxes = [b for b in (c.bounding_box() for c in page.locator("canvas").all()) if b]
    return max(boxes, key=lambda b: b["width"] * b["height"])


def view_area(page, img: np.ndarray) -> np.ndarray:
    """The 3D view of a page screenshot (without the axes gizmo's corner)."""
    b = view_box(page)
    x0, y0 = max(int(b["x"]), 0), max(int(b["y"]), 0)
    area = img[y0 : y0 + int(b["height"]), x0 : x0 + int(b["width"])].copy()
    area[-90:, :90] = 255
    return area


def coverage(page) -> float:
    """Share of the 3D view (beside the panel) that is not the white background."""
    area = view_area(page, screenshot(page))
    return float((np.abs(area - 255).max(axis=-1) > 24).mean())


def settled(page, timeout: float = 15.0) -> np.ndarray:
    """A screenshot of the 3D view once two in a row agree (the browser has redrawn)."""
    last = view_area(page, screenshot(page))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.6)
        now = view_area(page, screenshot(page))
        if np.abs(now - last).mean() < 0.5:
            return now
        last = now
    return last


def toggle(page, label: str) -> None:
    page.get_by_text(label, exact=True).click()


def show_only_the_map(page, app) -> None:
    """Hide every layer but the Gaussians; a click that a shift of the panel's layout sent
    elsewhere is made again."""
    from app.gui import LAYER_LABELS

    def only_the_map() -> bool:
        return all(app.scene.layer_visible(layer) == (layer == "splats") for layer in LAYER_LABELS)

    for label in NOT_THE_MAP:
        toggle(page, label)
    for _ in range(3):
        try:
            wait(only_the_map, timeout=5.0, what="only the Gaussians shown")
            return
        except TimeoutError:
            for layer, label in LAYER_LABELS.items():
                if app.scene.layer_visible(layer) != (layer == "splats"):
                    toggle(page, label)
    raise AssertionError(f"layers after three tries: { {layer: app.scene.layer_visible(layer) for layer in LAYER_LABELS} }")


def play_until_framed(page, app) -> float:
    """Press Play and poll the view until the map covers FRAMED_COVERAGE of it (or fail
    after PLAY_S); returns that coverage."""
    page.get_by_role("button", name="Play").click()
    t0, best, t_min = time.monotonic(), 0.0, None
    while (asked := time.monotonic() - t0) < PLAY_S:  # a screenshot asked for within PLAY_S counts
        c = coverage(page)
        best = max(best, c)
        if c >= MIN_COVERAGE and t_min is None:
            t_min = asked
        if c >= FRAMED_COVERAGE:
            print(f"[e2e] the map covers >= {100 * MIN_COVERAGE:.0f} % of the view in a screenshot taken {t_min:.1f} s after Play, "
                  f"{100 * c:.0f} % at {asked:.1f} s (frame {app.worker.state.frame}, {app.scene.num_splats} splats)", flush=True)
            return c
        time.sleep(0.5)
    raise AssertionError(f"within {PLAY_S} s of Play the map covered at most {100 * best:.1f} % of the view "
                         f"(frame {app.worker.state.frame}, {app.scene.num_splats} splats, Gaussians shown: {app.scene.layer_visible('splats')}, "
                         f"following: {app.view.follow}); expected >= {100 * FRAMED_COVERAGE:.0f} %")


def open_page(browser, app):
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(app.url)
    wait(lambda: app.server.get_clients(), what="the browser to connect")
    # viser's note that WebGL runs in software covers the top-left of the view.
    page.locator("button.mantine-Notification-closeButton").first.click(timeout=TIMEOUT * 1000)
    return page


@needs_chromium
def test_a_new_user_meets_the_viewer(browser, tmp_path):
    """The built-in scene, as the issue's first minute: start-up status, the first frame,
    a framed map after Play, keyboard, Fit / Top view, plots, timeline, colours, export."""
    from plyfile import PlyData

    # Dataset poses (tiny frames are too small for odometry); the default learned predictor.
    # The sequence is long enough that a fast machine is still playing when the test pauses it.
    app, gate = make_app(
        tmp_path, "synthetic:seed=5,frames=1000", "base: base.yaml\ntracker: {kind: gt}\neval: {every: 2}\n", (160, 120),
        gate_step="loading the predictor",
    )
    worker = app.worker
    t_start = time.monotonic()

    def phase(name: str) -> None:  # shown with the captured output when the test fails
        print(f"[e2e] {name}: {time.monotonic() - t_start:.1f} s", flush=True)

    try:
        assert gate.reached.wait(120), worker.state
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(app.url)
        # The start-up step shows within a second of the page's panel (viser's app takes a
        # few seconds to start in a software-rendering browser on a busy machine).
        page.get_by_text("Status", exact=True).wait_for(timeout=TIMEOUT * 1000)
        shown = time.monotonic()
        page.get_by_text("loading the predictor").wait_for(timeout=1000)
        phase(f"the step named {time.monotonic() - shown:.2f} s after the panel showed")
        assert "Starting up" in page.inner_text("body") and "✓ reading the first frame" in page.inner_text("body")
        # The first frame's frustum and image are already there, framed.
        assert app.scene.keyframe_ids() == [0] and app.scene.num_splats == 0
        page.locator("button.mantine-Notification-closeButton").first.click(timeout=TIMEOUT * 1000)
        frustum = wait(lambda: coverage(page) > 0.05 and coverage(page), what="the first frame's frustum and image in view")
        phase(f"start-up status and the first frame ({100 * frustum:.0f} % of the view)")
        gate.release.set()
        worker.wait_for(lambda s: s.activity == "ready", 3 * TIMEOUT)
        page.get_by_text("press Play or Step").wait_for(timeout=TIMEOUT * 1000)

        # After Play the map fills the view (measured with only the Gaussians shown).
        show_only_the_map(page, app)
        play_until_framed(page, app)
        assert app.view.follow and app.gui.follow.value  # following is the default while playing
        phase("framed after Play")

        # Keyboard: space pauses (early, so that the map stays small enough for a software-
        # rendering browser to take mouse input at once).
        page.evaluate("document.activeElement && document.activeElement.blur()")  # not the Play button
        page.keyboard.press("Space")
        s = worker.wait_for(lambda s: not s.playing and s.activity == "paused", TIMEOUT)
        assert app.view.follow  # pausing keeps the chase view
        phase(f"paused at frame {s.frame}")

        # Dragging the view releases "Follow camera" (a drag of about a second, as a hand makes it).
        page.mouse.move(250, 300)
        page.mouse.down()
        for i in range(1, 21):
            page.mouse.move(250 + 6 * i, 300 + 3 * i)
            page.wait_for_timeout(50)
        page.mouse.up()
        wait(lambda: not app.view.follow and not app.gui.follow.value, what="a drag to release Follow camera")
        phase("a drag released Follow camera")

        # The right arrow steps one frame.
        page.keyboard.press("ArrowRight")
        s = worker.wait_for(lambda s2: s2.frame == s.frame + 1 and s2.activity == "paused", TIMEOUT)
        assert 0 < app.scene.num_splats <= 10_000
        phase("keyboard")

        # Fit view and Top view frame the map and orbit its centre; they change what is seen.
        before = settled(page)
        client = next(iter(app.server.get_clients().values()))
        bounds = app.scene.bounds()
        moves = app.view.director.moves
        page.get_by_role("button", name="Fit view").click()
        wait(lambda: app.view.director.moves > moves, what="Fit view to move the camera")

        def orbits_the_map() -> bool:
            return bool(np.linalg.norm(client.camera.look_at - bounds.centre) < 1e-3)

        wait(orbits_the_map, what="the browser to orbit the map's centre")
        fit = settled(page)
        page.get_by_role("button", name="Top view").click()

        def looks_down() -> bool:
            d = client.camera.look_at - client.camera.position
            return orbits_the_map() and float(np.dot(d, app.view.up)) < -0.99 * float(np.linalg.norm(d))

        wait(looks_down, what="the browser camera to look down on the map")
        top = settled(page)
        assert np.abs(fit - before).mean() > 3.0 and np.abs(top - fit).mean() > 3.0, (np.abs(fit - before).mean(), np.abs(top - fit).mean())
        assert (np.abs(top - 255).max(axis=-1) > 24).mean() > 0.05  # the map is in the top view
        phase("fit and top view")

        # The live plots hold points, and the browser draws them (the FPS line's colour).
        assert all(len(app.gui.plots.series[k]) > 0 for k in ("psnr", "fps", "gaussians", "fitness"))
        plots = page.locator(".uplot")
        assert plots.count() == 4
        fps_plot = np.asarray(Image.open(io.BytesIO(plots.nth(1).screenshot())).convert("RGB"), dtype=np.int16)
        assert (np.abs(fps_plot - np.array([232, 89, 12])).max(axis=-1) < 40).sum() > 20
        phase("plots")

        # The timeline moves the camera to the first keyframe and shows its images.
        wait(lambda: len(app.scene.keyframe_ids()) >= 2, what="two keyframes")
        thumb = page.locator(".mantine-Slider-thumb").nth(1)  # Splat size, then Keyframe
        thumb.focus()
        page.keyboard.press("Home")
        k0 = app.scene.keyframe_ids()[0]
        worker.wait_for(lambda s: s.shown_keyframe == k0, TIMEOUT)
        T0 = app.scene.keyframe_pose(k0)
        wait(lambda: np.linalg.norm(client.camera.position - T0[:3, 3]) < 1e-3, what="the browser camera at the keyframe")
        page.get_by_text(f"Frame {k0} · keyframe (timeline)").wait_for(timeout=TIMEOUT * 1000)
        phase("timeline")

        # Colour mode and the splat style change what the browser draws.
        for label in NOT_THE_MAP:
            toggle(page, label)
        page.get_by_role("button", name="Fit view").click()
        rgb = settled(page)
        page.get_by_role("combobox", name="Colour").click()
        page.get_by_role("option", name="Semantic").click()
        worker.wait_for(lambda s: s.colour_mode == "Semantic", TIMEOUT)
        wait(lambda: np.abs(settled(page) - rgb).mean() > 2.0, what="the semantic colours")
        page.get_by_role("combobox", name="Splats").click()
        page.get_by_role("option", name="Points").click()
        wait(lambda: app.scene.splat_style[0] == "Points", what="the points style")
        phase("colour and style")

        # Export: the PLYs and the trajectory go into the output folder, one is downloaded,
        # and the status says where they went.
        name_box = page.locator("xpath=//label[text()='File name']/ancestor::div[contains(@class,'mantine-Flex-root')][1]//input")
        name_box.fill("e2e/test.ply")
        wait(lambda: app.gui.export_name.value == "e2e/test.ply", what="the file name to reach the server")
        page.get_by_role("combobox", name="File", exact=True).click()
        page.get_by_role("option", name="trajectory").click()
        wait(lambda: app.gui.export_file.value == "trajectory", what="the download choice")
        with page.expect_download(timeout=TIMEOUT * 1000) as download_info:
            page.get_by_role("button", name="Export", exact=True).click()
        worker.wait_for(lambda s: s.activity == "exported", TIMEOUT)
        out = (tmp_path / "out" / "e2e").resolve()
        data = PlyData.read(str(out / "test.ply"))
        assert data["vertex"].count == worker.state.num_gaussians and (out / "test_semantic.ply").is_file()
        download = download_info.value
        assert download.suggested_filename == "test_trajectory.txt"
        assert Path(download.path()).read_bytes() == (out / "test_trajectory.txt").read_bytes()
        page.get_by_text(f"Wrote test.ply, test_semantic.ply, test_trajectory.txt in {out}").wait_for(timeout=TIMEOUT * 1000)
        assert f"Exported: test.ply, test_semantic.ply, test_trajectory.txt in {out}" in page.inner_text("body")  # the status too
        phase("export")

        # A second tab sees the same session.
        other = browser.new_page(viewport={"width": 640, "height": 480})
        other.goto(app.url)
        other.get_by_text(f"Frame {worker.state.frame} / 1000").wait_for(timeout=TIMEOUT * 1000)
        other.close()
        page.close()
    finally:
        if gate is not None:
            gate.release.set()
        app.stop()
    assert not worker.alive


@needs_chromium
def test_a_real_recording_is_framed_after_play(browser, tmp_path, shared_data):
    """ICL-NUIM living room with the default system (its own tracker): the map fills the view."""
    app, _ = make_app(tmp_path, str(shared_data / "icl_livingroom1_micro"), "base: base.yaml\n", (160, 120))
    try:
        app.worker.wait_for(lambda s: s.activity in ("ready", "error"), 3 * TIMEOUT)
        assert app.worker.state.error is None, app.worker.state.error
        page = open_page(browser, app)
        page.get_by_text("press Play or Step").wait_for(timeout=TIMEOUT * 1000)
        wait(lambda: coverage(page) > 0.02, what="the first frame's frustum and image in view")  # WebGL draws
        show_only_the_map(page, app)
        play_until_framed(page, app)
        assert app.worker.state.tracking_ok and 0 < app.scene.num_splats <= 10_000
        page.close()
    finally:
        app.stop()
