"""Headless Chromium driven over WebDriver (selenium with Debian's chromedriver), for tests of pages
served on loopback. Why selenium: docs/dependencies.md. Where Chromium is missing a developer's run
skips (saying how to install it) and CI fails (``tests.environment.need_chromium``)."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from tests import polling
from tests.environment import need_chromium

T = TypeVar("T")

#: what Chromium needs on a closed network (no first-run, sync, component or background fetches,
#: which this machine's network refuses) and as root in a container (no sandbox, no GPU)
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--hide-scrollbars", "--force-device-scale-factor=1")


@contextlib.contextmanager
def chromium(workdir: Path, width: int = 1200, height: int = 900) -> Iterator[Any]:
    """A selenium ``WebDriver`` of a fresh headless Chromium (its profile and chromedriver's log
    under ``workdir``), quit on exit."""
    browser, driver_path = need_chromium()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = workdir / "chromium-profile"
    profile.mkdir(parents=True, exist_ok=True)
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser  # with the driver's path given too, Selenium Manager (a download) is never run
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}"):
        opts.add_argument(flag)
    service = Service(driver_path, log_output=str(workdir / "chromedriver.log"))
    driver = webdriver.Chrome(options=opts, service=service)
    try:
        driver.set_page_load_timeout(30)
        yield driver
    finally:
        driver.quit()


def wait_for(fn: Callable[[], T | None], timeout_s: float, what: str, poll_s: float = 0.2) -> T:
    """:func:`tests.polling.wait_for` where a WebDriver error (the page is being replaced by its
    own refresh) counts as not yet."""
    from selenium.common.exceptions import WebDriverException

    return polling.wait_for(fn, timeout_s, what, poll_s, retry_on=(WebDriverException,))


#: the page is loaded and painted: its images (figures) too
_READY = """return document.readyState === 'complete'
    && [...document.images].every(i => i.complete && i.naturalWidth > 0) ? performance.timeOrigin : null"""


def screenshot(driver: Any, path: Path, max_height: int = 4000) -> Path:
    """A PNG of the whole page (the window grown to the page's height, at most ``max_height``),
    taken of one loaded document: retried when the page's own refresh replaced it meanwhile."""
    width = driver.get_window_size()["width"]

    def take() -> bool:
        origin = driver.execute_script(_READY)
        if origin is None:
            return False
        # the window's outer height; headless Chromium keeps room for a (hidden) toolbar too
        height, extra = driver.execute_script("return [Math.ceil(document.documentElement.scrollHeight), "
                                              "window.outerHeight - window.innerHeight]")
        driver.set_window_size(width, min(max(int(height), 300), max_height) + int(extra))
        driver.save_screenshot(str(path))
        return driver.execute_script(_READY) == origin

    wait_for(take, 30, f"a screenshot of one loaded document of {driver.current_url}")
    return path


def check_png(path: Path, min_bytes: int = 8_000) -> tuple[int, int]:
    """``path`` is a real PNG picture, not a blank page: over ``min_bytes``, many colours, and at
    least 2 % of its pixels not (near) white. Returns its (width, height)."""
    from PIL import Image

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert len(data) > min_bytes, f"{path} is only {len(data)} bytes: a blank page?"
    with Image.open(path) as img:
        rgb = img.convert("RGB")
        w, h = rgb.size
        colours = rgb.getcolors(maxcolors=w * h)
        grey = rgb.convert("L").histogram()
    assert colours is not None and len(colours) >= 16, f"{path} has {len(colours or [])} colours: a blank page?"
    dark = sum(grey[:235]) / (w * h)
    assert dark > 0.02, f"only {dark:.1%} of {path} is not white: a blank page?"
    return w, h
