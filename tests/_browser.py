"""The browser the page tests drive: Debian's chromium through Playwright (no browser download).

Under CI=true a missing browser or Playwright FAILS the test instead of skipping it (.ci/run installs
chromium; the test extra installs Playwright)."""

import os
import shutil

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
IN_CI = os.environ.get("CI", "").lower() == "true"


def need_browser():
    """Chromium and Playwright, or skip (fail under CI=true)."""
    missing = None
    if CHROMIUM is None:
        missing = "Chromium is not installed (.ci/run installs Debian's chromium)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            missing = "playwright is not installed (pip install -e '.[test]')"
    if missing:
        if IN_CI:
            pytest.fail(f"{missing}; CI=true requires the browser tests to run")
        pytest.skip(missing)
