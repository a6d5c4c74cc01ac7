"""The review page as its user meets it: headless Chromium (Debian's ``chromium``, driven by
Playwright) on the loopback server. Accept a frame, fix one by dragging its corner, reject one,
answer and undo one, reload (the page resumes at the first frame not answered), then apply:
the dataset's files hold what was done. Skipped, saying so, where Chromium or Playwright is
absent; under ``VSWARM_REQUIRE_BROWSER`` (CI, which installs them) that is a failure."""

from __future__ import annotations

import csv
import json
import os
import shutil
import threading
from pathlib import Path

import pytest

from tests.conftest import video_of
from vswarm_train.formats import read_labelme
from vswarm_train.label.autolabel import label_dataset
from vswarm_train.label.config import LabelConfig
from vswarm_train.review.apply import apply_review
from vswarm_train.review.queue import ReviewConfig, build_queue, item_paths
from vswarm_train.review.server import ReviewState, make_server, page_url

REQUIRE_BROWSER = "VSWARM_REQUIRE_BROWSER"
# As the machine's notes advise for a closed network: no background connections, no GPU.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_or_skip() -> tuple[object, str]:
    """(playwright's sync_playwright, the chromium executable), or skip / fail saying why."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright, problem = None, "the playwright package is not installed"
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if sync_playwright is not None and executable is None:
        problem = "no chromium on PATH (Debian: apt-get install chromium)"
    if sync_playwright is None or executable is None:
        if os.environ.get(REQUIRE_BROWSER):
            pytest.fail(problem)
        pytest.skip(f"{problem} (set {REQUIRE_BROWSER}=1 to make this a failure)")
    return sync_playwright, executable


def test_review_page_in_chromium(synthetic_flight, tmp_path):
    sync_playwright, executable = chromium_or_skip()
    dataset = tmp_path / "ds"
    label_dataset([video_of(synthetic_flight)], dataset, LabelConfig(), names=["f0"])
    items = build_queue(dataset, ReviewConfig())
    state = ReviewState(dataset)
    server = make_server(state)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    screenshot = Path(os.environ.get("VSWARM_SCREENSHOT", tmp_path / "review_page.png"))
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1200, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))

            def at(k: int) -> None:  # the page shows queued frame k, its image drawn
                page.wait_for_function(f"document.getElementById('canvas').dataset.ready === '{k}'")

            def answered(kind: str) -> None:
                page.wait_for_function(
                    f"document.getElementById('status').textContent.startsWith('answered: {kind}')"
                )

            page.goto(page_url(server, state))
            at(0)
            page.keyboard.press("a")  # accept: the page moves on
            at(1)
            (box,) = read_labelme(item_paths(dataset, items[1])[0])[0]
            canvas = page.locator("#canvas").bounding_box()
            view = json.loads(page.locator("#canvas").get_attribute("data-view"))
            s = view["s"] * canvas["width"] / 960  # screen px per image px, zoomed in
            assert s > 2  # a window around the drone, not the whole 720 px frame
            x = canvas["x"] + (box.x2 - view["x0"]) * s
            y = canvas["y"] + (box.y2 - view["y0"]) * s
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.move(x + 10 * s, y + 8 * s, steps=5)
            page.mouse.up()
            answered("fix")
            page.screenshot(path=str(screenshot))
            page.keyboard.press("ArrowRight")
            at(2)
            page.keyboard.press("r")  # reject: no drone
            at(3)
            page.keyboard.press("a")
            at(4)
            page.keyboard.press("u")  # undo the accept of frame 3: back to it, unanswered
            at(3)
            page.wait_for_function(
                "document.getElementById('status').textContent === 'not answered'"
            )
            page.reload()  # resumes at the first frame not answered
            at(3)
            assert errors == []
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
    assert screenshot.stat().st_size > 10_000
    result = apply_review(dataset)
    assert (result.flights[0].reviewed, result.flights[0].rejected) == (2, 1)
    status = {r["index"]: r["status"] for r in csv.DictReader((dataset / "report/f0.csv").open())}
    frame = [str(int(item.frame[6:])) for item in items[:4]]
    assert [status[f] for f in frame] == ["reviewed", "reviewed", "rejected", "labelled"]
    (fixed,) = read_labelme(dataset / "labelme/f0" / f"{items[1].frame}.json")[0]
    assert fixed.x2 == pytest.approx(box.x2 + 10, abs=1.5)
    assert fixed.y2 == pytest.approx(box.y2 + 8, abs=1.5)
    assert (fixed.x1, fixed.y1) == pytest.approx((box.x1, box.y1), abs=0.01)
    assert not (dataset / "images/f0" / f"{items[2].frame}.png").exists()
    log = (dataset / "review" / "log.jsonl").read_text().splitlines()
    assert len(log) == 5  # accept, fix, reject, accept, undo
