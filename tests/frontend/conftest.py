"""Fixtures for the dashboard's acceptance tests: Debian's headless Chromium driven by pytest-playwright, and a
real `genulab serve` (SQLite, embedded worker, no demo) on 127.0.0.1 with two users in two clinics.

Playwright's own browser download is not used (it needs a CDN): the browser is the system's Chromium
(``/usr/bin/chromium``, Debian package ``chromium``; ``GENULAB_CHROMIUM`` names another binary).  Without it the
browser tests are skipped with the reason — and fail under ``CI=true``, so CI cannot go green without them.

The browser resolves no host name but 127.0.0.1 (``--host-resolver-rules``): the dashboard must be
self-contained (plotly served by the backend), and a test never reaches the network.  Requests that tried to
leave the machine are recorded (``PageWatch.external_requests``) so a test can assert there were none.

Screenshots go to ``$GENULAB_ARTIFACTS_DIR`` (default ``tests/frontend/artifacts/``, git-ignored).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.frontend.helpers import CHROMIUM_ARGS, VIEWPORT, PageWatch, chromium_executable, start_service

ARTIFACTS = Path(os.environ.get("GENULAB_ARTIFACTS_DIR") or Path(__file__).parent / "artifacts")


def require_chromium() -> str:
    path = chromium_executable()
    if path is None:
        reason = ("no system Chromium (/usr/bin/chromium: `apt-get install -y chromium`, or set GENULAB_CHROMIUM); "
                  "the dashboard's browser tests cannot run")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason, pytrace=False)
        pytest.skip(reason)
    return path


# ---- pytest-playwright overrides ------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def browser_type_launch_args(pytestconfig) -> dict:
    args = {"executable_path": require_chromium(), "args": list(CHROMIUM_ARGS), "timeout": 60_000}
    if pytestconfig.getoption("--headed"):
        args["headless"] = False
    return args


@pytest.fixture(scope="session")
def browser_context_args() -> dict:
    return {"viewport": VIEWPORT, "locale": "en-GB", "timezone_id": "Europe/Brussels"}


# pytest-playwright keeps one Playwright (and its asyncio loop, marked as running on the main thread) for the
# whole session; any later test that calls asyncio.run() would then fail.  Here it lives for one module.
@pytest.fixture(scope="module")
def playwright():
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    yield pw
    pw.stop()


@pytest.fixture(scope="module")
def browser_type(playwright, browser_name):
    return getattr(playwright, browser_name)


@pytest.fixture(scope="module")
def launch_browser(browser_type_launch_args, browser_type):
    def launch(**kwargs):
        return browser_type.launch(**{**browser_type_launch_args, **kwargs})
    return launch


@pytest.fixture(scope="module")
def browser(launch_browser):
    b = launch_browser()
    yield b
    b.close()


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    ignore = ARTIFACTS / ".gitignore"
    if not ignore.exists():
        ignore.write_text("*\n!.gitignore\n")
    return ARTIFACTS


# ---- servers ---------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """One `genulab serve` per test module."""
    svc = start_service(tmp_path_factory.mktemp("frontend"))
    yield svc
    svc.stop()


# ---- pages -----------------------------------------------------------------------------------------------------

@pytest.fixture
def watched_page(page):
    """pytest-playwright's page (1366×768, a fresh context) with a PageWatch attached: ``(page, watch)``."""
    page.set_default_timeout(30_000)
    return page, PageWatch().attach(page)
