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
