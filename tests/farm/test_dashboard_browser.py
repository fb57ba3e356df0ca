"""Issue 21, item 4: the dashboard in a real browser. Headless Chromium (Debian's, driven by
selenium through Debian's chromedriver) opens `farm dashboard` of a real coordinator (real Zenoh on
loopback, a real DuckDB file) while real worker processes run a small campaign: the pages load,
show the campaign, and update by their own refresh (the test never reloads them) as evaluations
land. A screenshot of each page is taken to the test's temporary folder and checked to be a real
picture; with ``BOFARM_SCREENSHOTS=DIR`` they are also copied to DIR (how docs/img is refreshed:
docs/cli.md, "farm dashboard").

Without Chromium a developer's run skips, saying how to install it; under CI it fails."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from PIL import Image

from coordinator.demo import LocalFarm
from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest
from tests.browser import check_png, chromium, screenshot, wait_for
from tests.environment import need_chromium
from tests.farm.test_dashboard import dashboard_process
from tests.farm.test_resume import CAMPAIGN, N_EVALS

#: the cells' text of the table row whose first cell is arguments[0] (null: no such row)
ROW = """const row = [...document.querySelectorAll('tr')].find(r => r.cells[0] && r.cells[0].innerText.trim() === arguments[0]);
return row ? [...row.cells].map(c => c.innerText.trim()) : null;"""
#: the cells' text of the rows of the runs table (their first cell: CAMPAIGN/RUN)
RUNS = """return [...document.querySelectorAll('tr')].filter(r => r.cells[0].tagName === 'TD'
    && r.cells[0].innerText.trim().startsWith(arguments[0] + '/')).map(r => [...r.cells].map(c => c.innerText.trim()));"""
#: the page's figures that loaded
FIGURES = "return [...document.images].filter(i => i.complete && i.naturalWidth > 100).map(i => i.alt);"


def text(driver: Any) -> str:
    return driver.execute_script("return document.readyState === 'complete' ? document.body.innerText : ''")


def evaluations(driver: Any, cid: str) -> int | None:
    """The campaign's evaluations on the campaign list (the ``done/planned`` cell), None: not shown."""
    cells = driver.execute_script(ROW, cid)
    return int(cells[5].split("/")[0]) if cells else None


def runs_of(driver: Any, cid: str) -> list[list[str]]:
    """The campaign page's runs: run, object, condition, state, evaluations, best, final mean, ..."""
    return driver.execute_script(RUNS, cid)


def click(driver: Any, link_text: str) -> None:
    """Follow the link ``link_text`` (found again if the page's own refresh replaced it meanwhile)."""
    wait_for(lambda: driver.find_element("link text", link_text).click() or True, 10, f"a click on {link_text!r}")


def test_dashboard_in_a_browser_follows_a_running_campaign(tmp_path: Path) -> None:
    need_chromium()  # before the farm starts: a skip costs nothing
    shots = tmp_path / "shots"
    shots.mkdir()
    with LocalFarm(db=tmp_path / "farm.duckdb", workers=2, evaluator="trivial:0.4",
                   service_kw={"live_copy_s": 0.3}) as farm:
        # the dashboard and the browser start while the workers do
        with dashboard_process(farm, refresh_s=1) as base, chromium(tmp_path) as browser, \
                ControlClient(farm.endpoint, timeout_s=10) as control:
            farm.wait_for_workers(timeout_s=90)
            browser.get(base)  # the one navigation to / : what follows is the page's own refresh
            home = wait_for(lambda: "no campaign yet" in (t := text(browser)) and "local-w1" in t and t, 30,
                            "the (empty) campaign list with both workers")
            assert browser.title == "bofarm farm · bofarm" and "local-w0" in home, home

            cid = control.request(SubmitRequest(text=CAMPAIGN)).campaign_id
            first = wait_for(lambda: evaluations(browser, cid), 60, f"campaign {cid} with evaluations on the list")
            later = wait_for(lambda: (n := evaluations(browser, cid)) is not None and n > first and n,
                             60, f"more than {first} evaluations of {cid} on the list")
            assert browser.current_url == base  # updated by itself, not by the test
            recorded = control.request(StatusRequest(campaign_id=cid)).campaigns[0].evaluations
            assert first < later <= recorded <= N_EVALS, (first, later, recorded)
            cells = wait_for(lambda: browser.execute_script(ROW, cid), 10, f"the row of {cid}")
            assert cells[1] == "resume" and cells[5].endswith(f"/{N_EVALS}"), cells
            check_png(screenshot(browser, shots / "dashboard_campaigns.png"))

            # a campaign's page, while it runs: its runs' evaluations grow by the page's own refresh
            browser.get(f"{base}campaign/{cid}")
            wait_for(lambda: runs_of(browser, cid), 30, "the campaign's runs")

            def total() -> int | None:
                rows = runs_of(browser, cid)
                return sum(int(r[4]) for r in rows) if rows else None

            now = wait_for(total, 30, "the runs' evaluations")
            wait_for(lambda: (t := total()) is not None and t > now, 60, f"more than {now} evaluations on the runs")
            assert browser.current_url == f"{base}campaign/{cid}"

            wait_for(lambda: control.request(StatusRequest(campaign_id=cid)).campaigns[0].state == "done", 120,
                     f"campaign {cid} done")
            # one document showing it done, all its evaluations and the three figures (the live
            # copy and the figures follow the coordinator by a few seconds)
            page, runs = wait_for(lambda: "state: done" in (t := text(browser)) and total() == N_EVALS
                                  and len(browser.execute_script(FIGURES)) == 3 and (t, runs_of(browser, cid)),
                                  60, "the campaign page showing it done, with its three figures")
            assert "elbow_large" in page and "elbow_small" in page, page
            assert sorted((r[1], r[2]) for r in runs) == [("elbow_large", "bounds"), ("elbow_large", "none"),
                                                          ("elbow_small", "none"), ("elbow_small", "none")], runs
            assert {r[3] for r in runs} == {"done"} and total() == N_EVALS, runs
            check_png(screenshot(browser, shots / "dashboard_campaign.png"))

            # a run's page: its iterations and the chosen point
            run_id = next(r[0] for r in runs if r[1:3] == ["elbow_large", "bounds"])
            click(browser, run_id)
            wait_for(lambda: "Iterations (12)" in text(browser), 30, f"the iterations of {run_id}")
            page = text(browser)
            assert browser.title == f"run {run_id} · bofarm" and "Chosen point" in page, page
            check_png(screenshot(browser, shots / "dashboard_run.png"))

            # the campaign's full report, linked from its page
            browser.get(f"{base}campaign/{cid}")
            wait_for(lambda: "full report" in text(browser), 30, "the campaign page again")
            click(browser, "full report")
            wait_for(lambda: len(browser.execute_script(FIGURES)) >= 3, 60, "the report's figures")
            check_png(screenshot(browser, shots / "dashboard_report.png"))

            # the list again, the campaign done; then an unknown campaign: a 404 page
            browser.get(base)
            cells = wait_for(lambda: (c := browser.execute_script(ROW, cid)) and c[5].startswith(f"{N_EVALS}/") and c,
                             30, f"all {N_EVALS} evaluations on the list")
            assert cells[2] == "done" and cells[4] == "4/4", cells
            browser.get(f"{base}campaign/nope")
            assert "Not found" in text(browser) and "no campaign 'nope'" in text(browser)
    out = os.environ.get("BOFARM_SCREENSHOTS")
    if out:  # docs/img is refreshed by hand (docs/cli.md, "farm dashboard"), never by an ordinary run
        Path(out).mkdir(parents=True, exist_ok=True)
        for p in sorted(shots.glob("*.png")):
            shutil.copyfile(p, Path(out) / p.name)


def test_check_png_tells_a_blank_page_from_a_screenshot(tmp_path: Path) -> None:
    blank = tmp_path / "blank.png"
    Image.new("RGB", (1200, 900), "white").save(blank)
    with pytest.raises(AssertionError, match="blank page"):
        check_png(blank, min_bytes=0)
    shot = Path(__file__).resolve().parents[2] / "docs" / "img" / "dashboard_campaigns.png"
    assert check_png(shot)[0] == 1200  # the screenshot in the README passes
