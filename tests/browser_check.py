"""Whether the viewer's browser test can run here, and what to do when it cannot."""

from pathlib import Path


def missing_browser_action(chromium: Path, environ) -> tuple[str, str] | None:
    """None when ``chromium`` exists; else ("skip" | "fail", a one-line reason).

    A newcomer without a browser gets a skip naming how to get one; with
    ``MCR_OPT_REQUIRE_BROWSER=1`` (``.ci/run`` sets it after installing chromium) the
    same absence is a failure, so CI always runs the test.
    """
    if chromium.exists():
        return None
    reason = (f"no browser at {chromium}: apt-get install chromium (or set MCR_OPT_CHROMIUM "
              "to a Chromium binary) to run the viewer's browser test")
    return ("fail" if environ.get("MCR_OPT_REQUIRE_BROWSER") == "1" else "skip"), reason
