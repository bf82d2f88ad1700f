"""``mcr-opt view``: one self-contained page, drawn in a real Chromium, its slider moving the robot."""

import json
import re

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.lumen import Tube, smooth_centerline
from mcr_opt.view.scene import ROBOT_TRACE, row_errors_mm, tube_mesh
from small_solutions import solution_doc

LOAD_TIMEOUT_MS = 180_000  # parsing 5 MB of plotly.js in a software-rendered browser on a loaded machine


@pytest.fixture(scope="module")
def view_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("view")
    doc = solution_doc()
    doc["robot"]["diameter_m"] = 2e-3
    doc["lumen"] = {"radius_mm": [3.0, 3.5, 4.0], "margin_mm": 0.5}
    (folder / "solution.json").write_text(json.dumps(doc))
    assert main(["simulate", str(folder / "solution.json"), "-o", str(folder / "sim.json")]) == 0
    out = folder / "view.html"
    assert main(["view", str(folder / "solution.json"), "--sim", str(folder / "sim.json"), "-o", str(out)]) == 0
    return out


def test_page_is_self_contained(view_file):
    html = view_file.read_text()
    # without --sim the page replays the solution itself: the same frames as simulate's
    again = view_file.with_name("again.html")
    assert main(["view", str(view_file.with_name("solution.json")), "-o", str(again)]) == 0
    frames = re.compile(r'"name":"(\d+)"')
    assert set(frames.findall(again.read_text())) == set(frames.findall(html)) == {str(r) for r in range(20)}
    assert "plotly.js v" in html  # inlined, not fetched
    assert not re.search(r"<script[^>]+src=", html)  # (the browser test also sees no request leave)


def test_row_error_is_the_distance_from_the_path():
    """A robot 1 mm beside a straight path, parallel to it: 1 mm at every point."""
    path = np.array([[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02]])
    robot = np.array([[0, 0, 0], [1e-3, 0, 0.005], [1e-3, 0, 0.01]])
    assert row_errors_mm([robot], path)[0] == pytest.approx((np.hypot(1, 0) + 1.0) / 2, abs=1e-9)


def test_lumen_mesh_lies_on_the_wall():
    """Every vertex of the tube is at the lumen's radius from the centreline (the mesh is the wall)."""
    path = np.array([[0, 0, 0], [0, 0, 0.01], [0.004, 0, 0.019]])
    radius = np.array([3e-3, 3.5e-3, 4e-3])
    x, y, z, i, j, k = tube_mesh(path, radius)
    curve, r = smooth_centerline(path, radius)
    pr = Tube(curve, r).project(np.c_[x, y, z] / 1e3)
    assert np.allclose(pr.distance, pr.radius, rtol=0.02)
    assert max(max(i), max(j), max(k)) < len(x)


def test_drawn_in_chromium_and_the_slider_moves_the_robot(view_file, page):
    problems, requests = [], []
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("request", lambda r: None if r.url.startswith(("file:", "data:", "blob:")) else requests.append(r.url))
    page.goto(view_file.as_uri(), wait_until="commit")
    page.wait_for_selector("#mcr-opt-view .main-svg", timeout=LOAD_TIMEOUT_MS)
    page.wait_for_function("() => document.getElementById('mcr-opt-view')._fullData !== undefined",
                           timeout=LOAD_TIMEOUT_MS)
    # a drawing: the 3-D scene's WebGL canvas, of a real size
    size = page.evaluate("() => { const c = document.querySelector('#mcr-opt-view canvas');"
                         " return c ? [c.width, c.height] : [0, 0]; }")
    assert min(size) > 100, size
    tip = f"() => Array.from(document.getElementById('mcr-opt-view')._fullData[{ROBOT_TRACE}].z).slice(-1)[0]"
    first = page.evaluate(tip)
    rail = page.locator("#mcr-opt-view .slider-rail-rect").bounding_box()
    page.mouse.click(rail["x"] + rail["width"] - 1, rail["y"] + rail["height"] / 2)  # the last row
    page.wait_for_function(f"() => ({tip})() > {first} + 0.01", timeout=LOAD_TIMEOUT_MS)
    title = page.evaluate("() => document.getElementById('mcr-opt-view').layout.title.text")
    assert "row 20/20: 20.0 mm inserted" in title and "clearance" in title
    assert page.evaluate(tip) > 15  # the robot's tip near full insertion, mm
    page.wait_for_timeout(500)
    assert not problems and not requests, (problems, requests)


def test_missing_browser_skips_for_a_newcomer_and_fails_in_ci(tmp_path):
    """No browser: a skip naming how to get one; with MCR_OPT_REQUIRE_BROWSER=1 (CI), a failure."""
    from browser_check import missing_browser_action

    absent = tmp_path / "chromium"
    action, reason = missing_browser_action(absent, {})
    assert action == "skip" and "apt-get install chromium" in reason and "\n" not in reason
    assert missing_browser_action(absent, {"MCR_OPT_REQUIRE_BROWSER": "1"})[0] == "fail"
    absent.write_text("")
    assert missing_browser_action(absent, {"MCR_OPT_REQUIRE_BROWSER": "1"}) is None
