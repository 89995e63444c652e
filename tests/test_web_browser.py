"""The web view in a real browser: headless Chromium (Debian's chromium + chromium-driver) driven by
Selenium against ``deploy.web`` on 127.0.0.1 with the fake brick and ../shared/data/robot_frames.

Skipped, saying why, only when chromium, chromedriver or selenium is absent (CI installs them).
``SPN_WEB_SCREENSHOTS=docs/img`` also writes the guide's screenshots there.
"""

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_web_support import LEFT_POWERS, OOD_THRESHOLD, frames_dir, npz_policy, running_view  # noqa: E402,F401

from deploy.runtime import load_policy  # noqa: E402
from spn_torch.lane.datasets import load_lane_data  # noqa: E402
from spn_torch.lane.recordings import load_recordings  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync")
UP_POWERS = {1: 60, 2: 60}
OFF = {1: 0, 2: 0}


def _missing() -> str:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    for path, package in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromium-driver")):
        if not os.access(path, os.X_OK):
            return f"{path} is absent (apt-get install {package}; .ci/run installs it)"
    return ""


@pytest.fixture(scope="module")
def browser():
    reason = _missing()
    if reason:
        pytest.skip(reason)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    profile = tempfile.mkdtemp(prefix="spn-web-chromium-")
    for flag in (*FLAGS, f"--user-data-dir={profile}", "--window-size=1280,800"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(20)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def until(predicate, timeout: float = 5.0, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def text(browser, element_id: str) -> str:
    from selenium.webdriver.common.by import By

    return " ".join(browser.find_element(By.ID, element_id).text.split())


def recorded_count(browser) -> int:
    """Frames the recording badge counts ("● REC 12"); 0 while it still says "not recording"
    (the page learns of a started recording at its next status poll)."""
    last = text(browser, "recBadge").split()[-1:]
    return int(last[0]) if last and last[0].isdigit() else 0


def click(browser, selector: str) -> None:
    from selenium.webdriver.common.by import By

    browser.find_element(By.CSS_SELECTOR, selector).click()


def press(browser, key: str) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    browser.find_element(By.TAG_NAME, "body").send_keys(getattr(Keys, key, key))


def open_page(browser, run) -> None:
    browser.get(run.url("/"))
    until(lambda: browser.execute_script("const i = document.getElementById('frame');"
                                         "return i.complete && i.naturalWidth > 0 && i.dataset.frame !== undefined"),
          10, "the first camera frame on the page")


def manual(browser, run) -> None:
    click(browser, ".seg button[data-mode=manual]")
    until(lambda: run.view.control.mode == "manual", what="manual mode")
    until(lambda: "manual" in text(browser, "mode"), what="the page to show manual mode")


def test_page_shows_live_frames_probabilities_and_the_unfamiliar_flag(browser, npz_policy, frames_dir, tmp_path):
    images = np.stack([cv2.imread(str(p)) for p in sorted(frames_dir.glob("*.png"))])
    probs, log_px = load_policy(npz_policy).predict_with_evidence(images)
    expected = {f"UP {p[0]:.2f}" for p in probs}
    assert len(expected) >= 2 and (log_px < OOD_THRESHOLD).any() and not (log_px < OOD_THRESHOLD).all()
    with running_view(npz_policy, frames_dir, tmp_path) as run:
        open_page(browser, run)
        shown_frames, shown_up, flagged = set(), set(), set()
        end = time.monotonic() + 6.0  # until the page has shown enough (about 1 s), at most 6 s
        while time.monotonic() < end and not (len(shown_frames) >= 4 and len(shown_up) >= 2 and len(flagged) == 2):
            state = browser.execute_script(
                "return [document.getElementById('frame').dataset.frame, document.getElementById('p-UP').textContent,"
                " getComputedStyle(document.getElementById('ood')).display]")
            shown_frames.add(int(state[0]))
            shown_up.add(state[1])
            flagged.add(state[2])
            time.sleep(0.03)
        assert len(shown_frames) >= 4, shown_frames  # the image keeps updating (20 fps replay)
        assert shown_up <= expected and len(shown_up) >= 2, (shown_up, expected)  # the policy's own numbers
        assert flagged == {"block", "none"}  # the unfamiliar frame is flagged, the others not
        assert "stopped" in text(browser, "mode") and "connected" in text(browser, "conn")
        assert "left 0" in text(browser, "powers")
        assert all(p == 0 for _, p in run.outputs())


def test_left_key_in_manual_mode_drives_and_the_deadman_stops_a_frozen_page(browser, npz_policy, frames_dir,
                                                                           tmp_path):
    with running_view(npz_policy, frames_dir, tmp_path) as run:
        open_page(browser, run)
        press(browser, "ARROW_LEFT")  # not in manual mode: refused, nothing moves
        until(lambda: "manual mode" in text(browser, "msg"), what="the refusal on the page")
        assert all(p == 0 for _, p in run.outputs())
        manual(browser, run)
        press(browser, "ARROW_LEFT")
        until(lambda: run.last_powers() == LEFT_POWERS, what="the fake brick to receive the LEFT powers")
        time.sleep(0.8)  # the page's heartbeats keep a held command alive twice the 0.4 s deadman
        assert run.last_powers() == LEFT_POWERS and run.view.control.deadman_trips == 0
        until(lambda: "left 40 right 60" in text(browser, "powers"), what="the page to show the motor powers")
        browser.execute_cdp_cmd("Page.setWebLifecycleState", {"state": "frozen"})  # the page stops sending
        frozen = time.monotonic()
        until(lambda: run.last_powers() == OFF, 2.0, "the deadman stop")
        waited = time.monotonic() - frozen
        browser.execute_cdp_cmd("Page.setWebLifecycleState", {"state": "active"})
        assert run.view.control.deadman_trips == 1 and waited < 0.5, waited


def test_closing_the_page_stops_the_motors(browser, npz_policy, frames_dir, tmp_path):
    with running_view(npz_policy, frames_dir, tmp_path) as run:
        open_page(browser, run)
        manual(browser, run)
        click(browser, ".pad button[data-cmd=up]")  # the on-screen button
        until(lambda: run.last_powers() == UP_POWERS, what="UP powers")
        closed = time.monotonic()
        browser.get("about:blank")
        until(lambda: run.last_powers() == OFF, 2.0, "motors off after the page closed")
        assert time.monotonic() - closed < 0.5


def test_recording_from_the_page_is_training_data(browser, npz_policy, frames_dir, tmp_path):
    from selenium.webdriver.common.by import By

    with running_view(npz_policy, frames_dir, tmp_path, "--record-fps", "20") as run:
        open_page(browser, run)
        manual(browser, run)
        browser.find_element(By.ID, "session").send_keys("from_browser")
        click(browser, "#recBtn")
        until(lambda: "REC" in text(browser, "recBadge"), what="the recording badge")
        for key in ("ARROW_LEFT", "ARROW_UP"):
            press(browser, key)
            time.sleep(0.4)
        press(browser, "SPACE")
        until(lambda: run.last_powers() == OFF, what="STOP")
        count = until(lambda: recorded_count(browser), what="frames counted on the page")
        click(browser, "#recBtn")
        until(lambda: not run.view.recorder.recording, what="the recording to stop")
    session = tmp_path / "recordings" / "from_browser"
    frames, labels, report = load_recordings(session)
    assert len(frames) >= max(count, 6) and set(labels.tolist()) == {0, 1} and not report.skipped
    data = load_lane_data({"source": "recording", "dir": str(tmp_path / "recordings"), "test_fraction": 0.3,
                           "seed": 0})  # what train.py data=recording calls
    assert len(data.train_labels) + len(data.test_labels) == len(frames)


def test_token_page_and_screenshots(browser, npz_policy, frames_dir, tmp_path):
    with running_view(npz_policy, frames_dir, tmp_path, host="0.0.0.0") as run:
        browser.get(run.base + "/")
        assert "token" in browser.find_element("tag name", "body").text  # 401 without the token
        open_page(browser, run)
        manual(browser, run)  # the page sends the token from its URL with every request
        browser.find_element("id", "session").send_keys("track1")
        click(browser, "#recBtn")
        press(browser, "ARROW_LEFT")
        until(lambda: run.last_powers() == LEFT_POWERS, what="LEFT powers through the token page")
        until(lambda: recorded_count(browser) >= 3, what="recorded frames")
        out = Path(os.environ.get("SPN_WEB_SCREENSHOTS") or tmp_path)
        out.mkdir(parents=True, exist_ok=True)
        for name, (w, h) in (("web_view.png", (1280, 800)), ("web_view_phone.png", (390, 844))):
            browser.set_window_size(w, h)
            time.sleep(0.3)
            inner = browser.execute_script("return [window.innerWidth, document.documentElement.scrollWidth]")
            assert inner[1] <= inner[0], f"{name}: the page is wider than the window {inner}"
            heights = browser.execute_script("return [...document.querySelectorAll('.pad button')]"
                                             ".map(b => b.getBoundingClientRect().height)")
            assert min(heights) >= 44, heights  # thumb-sized buttons
            if name.endswith("phone.png"):  # the whole page, as the phone scrolls through it
                browser.set_window_size(w, h + browser.execute_script(
                    "return document.documentElement.scrollHeight - window.innerHeight"))
                time.sleep(0.2)
            browser.save_screenshot(str(out / name))
            assert (out / name).stat().st_size > 10_000
        browser.set_window_size(1280, 800)
        press(browser, "SPACE")
