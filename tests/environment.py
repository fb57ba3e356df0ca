"""What a test needs from the machine beyond the Python packages (root, namespaces, openssl).

Where it is missing, a developer's run skips the test with the reason; under CI (``CI`` set:
``.ci/run`` runs as root on a full Linux) the real path must run, so it fails instead.
"""

from __future__ import annotations

import os
import shutil

import pytest


def skip_unless_ci(why: str) -> None:
    """Skip with ``why`` on a developer's machine; fail with it under CI."""
    if os.environ.get("CI"):
        pytest.fail(f"{why} (CI must run this path)")
    pytest.skip(why)


def need_openssl() -> None:
    """The openssl command, which the certificate helpers run."""
    if shutil.which("openssl") is None:
        skip_unless_ci("needs the openssl command")


CHROMIUM_INSTALL = "apt-get install -y chromium chromium-driver"


def need_chromium() -> tuple[str, str]:
    """Chromium and its WebDriver (Debian's ``chromium`` and ``chromium-driver``): their paths."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        missing = " and ".join(n for n, p in (("chromium", browser), ("chromedriver", driver)) if p is None)
        skip_unless_ci(f"needs headless Chromium and its WebDriver ({missing} not on PATH): "
                       f"install them with `{CHROMIUM_INSTALL}` (Debian; .ci/run does this)")
    return browser, driver  # type: ignore[return-value]
