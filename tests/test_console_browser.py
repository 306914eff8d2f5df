"""The web console in a real browser (headless Chromium driven by Playwright), against the service on loopback.

It loads with no console errors and asks nothing of any other host (it works offline), plans a scenario typed
into its form, shows the plan (buildings, fence, pads, one path per drone), the slider moves the drones, and a
flight on the simulated fleet shows the live vehicles moving with their status. Screenshots go to the test's
temporary directory. Uses the system Chromium (/usr/bin/chromium; `apt-get install -y chromium`), never a
downloaded browser.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _service_helpers import SMALL_TOML

from gcs_planner.server.app import ServerConfig
from gcs_planner.server.serving import ServerThread

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium: the console's browser test "
                                                              "needs the system Chromium (apt-get install -y chromium)")


@pytest.fixture()
def page(tmp_path: Path) -> Iterator[tuple[Any, str, list[str]]]:
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip extra 'browser')")
    with ServerThread(ServerConfig(store_dir=tmp_path / "store")) as url, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            pg = browser.new_page(viewport={"width": 1400, "height": 900})
            problems: list[str] = []
            pg.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            pg.on("pageerror", lambda e: problems.append(f"page error: {e}"))

            def only_the_service(route: Any) -> None:
                if route.request.url.startswith(url) or route.request.url.startswith("data:"):
                    route.continue_()
                else:
                    problems.append(f"request to another host: {route.request.url}")
                    route.abort()

            pg.route("**/*", only_the_service)
            yield pg, url, problems
        finally:
            browser.close()


def _expect() -> Any:
    """playwright's expect (it waits without evaluating strings in the page: the console's CSP forbids eval)."""
    from playwright.sync_api import expect

    return expect


def _transform(pg: Any, selector: str) -> str:
    return str(pg.get_attribute(selector, "transform"))


def test_console_plans_replays_and_flies(page: tuple[Any, str, list[str]], tmp_path: Path) -> None:
    pg, url, problems = page
    pg.goto(url + "/")
    pg.wait_for_selector("#new-plan[open]")
    pg.fill("#scenario", SMALL_TOML)
    pg.click("#submit-plan")
    pg.wait_for_selector("#path-1", timeout=120_000)
    assert "small-2" in pg.text_content("#plan-title")
    assert "Verified" in pg.text_content("#verdict")
    assert pg.locator("#layer-buildings rect").count() > 10
    assert pg.locator("#layer-fence rect").count() == 1
    assert pg.locator("#layer-pads rect").count() == 2
    assert pg.locator(".drone-path").count() == 2
    assert pg.locator("#plan-list li").count() == 1
    assert pg.evaluate("document.getElementById('plan-png').naturalWidth") > 100  # plan.png was served and drawn

    # the slider replays the plan: the drones move
    start = [_transform(pg, f"#drone-{k}") for k in (0, 1)]
    maximum = float(pg.get_attribute("#time", "max"))
    assert maximum > 60
    pg.fill("#time", f"{maximum / 2:.1f}")
    middle = [_transform(pg, f"#drone-{k}") for k in (0, 1)]
    assert all(a != b for a, b in zip(start, middle, strict=True)), (start, middle)
    assert f"{maximum / 2:.1f} s" in pg.text_content("#time-label")
    pg.screenshot(path=str(tmp_path / "console-plan.png"))

    expect = _expect()
    pg.click("#verify")
    expect(pg.locator("#check-result")).to_contain_text("verified again from the files: OK")
    pg.click("#check")
    expect(pg.locator("#check-result")).to_contain_text("every vehicle passes the pre-upload checks")

    # a flight on the simulated fleet: live vehicles over the plan, with their status
    pg.fill("#speedup", "15")
    pg.click("#fly")
    pg.wait_for_selector("#live-0", timeout=60_000)
    pg.wait_for_selector("#live-1", timeout=60_000)
    pg.wait_for_selector("#vehicles tr[data-phase='flying']", timeout=60_000)
    seen = _transform(pg, "#live-0")
    moved = False
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not moved:
        time.sleep(0.3)
        moved = _transform(pg, "#live-0") != seen
    assert moved, "the live vehicle did not move"
    assert pg.locator("#vehicles tbody tr").count() == 2
    assert "separation now" in pg.text_content("#separation")
    assert "running" in pg.text_content("#run-status")
    pg.screenshot(path=str(tmp_path / "console-flight.png"))
    expect(pg.locator("#run-result")).to_contain_text("every vehicle completed", timeout=120_000)
    assert pg.locator("#vehicles tr[data-phase='completed']").count() == 2
    assert pg.locator(".trail").count() == 2
    assert pg.text_content("#alarms") == ""
    pg.screenshot(path=str(tmp_path / "console-flight-done.png"))
    assert not problems, problems
    for name in ("console-plan.png", "console-flight.png", "console-flight-done.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    print(f"screenshots in {tmp_path}")


def test_console_shows_a_refused_scenario(page: tuple[Any, str, list[str]]) -> None:
    pg, url, problems = page
    pg.goto(url + "/")
    pg.wait_for_selector("#new-plan[open]")
    pg.fill("#scenario", SMALL_TOML.replace("drones = 2\n", ""))
    pg.click("#submit-plan")
    _expect()(pg.locator("#plan-error")).to_contain_text("missing key fleet.drones")
    # the 400 is the answer, shown on the page; the page itself logs nothing
    assert all("400" in p and "Failed to load resource" in p for p in problems), problems
