"""The viewer's browser tests run Debian's chromium through Playwright.

Without a browser they skip with the reason (a newcomer's test command passes); with
``MCR_OPT_REQUIRE_BROWSER=1`` (``.ci/run`` sets it and installs chromium) a missing
browser fails them instead, so CI always runs them.
"""

import os
from pathlib import Path

import pytest
from browser_check import missing_browser_action

CHROMIUM = Path(os.environ.get("MCR_OPT_CHROMIUM", "/usr/bin/chromium"))
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """pytest-playwright's launch, with the system browser (browser downloads are not reachable)."""
    action = missing_browser_action(CHROMIUM, os.environ)
    if action is not None:
        (pytest.fail if action[0] == "fail" else pytest.skip)(action[1])
    return {**browser_type_launch_args, "executable_path": str(CHROMIUM), "args": ARGS}
