"""The viewer's browser tests run Debian's chromium (.ci/run installs it) through Playwright."""

import os
from pathlib import Path

import pytest

CHROMIUM = Path(os.environ.get("MCR_OPT_CHROMIUM", "/usr/bin/chromium"))
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """pytest-playwright's launch, with the system browser (browser downloads are not reachable)."""
    if not CHROMIUM.exists():
        if os.environ.get("MCR_OPT_NO_BROWSER"):
            pytest.skip(f"MCR_OPT_NO_BROWSER is set and there is no {CHROMIUM}")
        pytest.fail(f"{CHROMIUM} is missing: apt-get install chromium (or set MCR_OPT_CHROMIUM; "
                    "MCR_OPT_NO_BROWSER=1 skips these tests, saying so)")
    return {**browser_type_launch_args, "executable_path": str(CHROMIUM), "args": ARGS}
