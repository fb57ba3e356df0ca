"""Issue 21, item 3: the read-only dashboard (`farm dashboard`). Pages rendered from a real memory
file (fast), and end to end: a real coordinator running a small campaign on real local workers,
`farm dashboard` in its own process, fetched over HTTP while the campaign runs."""

from __future__ import annotations

import contextlib
import re
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from coordinator.dashboard import Dashboard, make_server
from coordinator.demo import LocalFarm, stop_process, subprocess_env
from memory import CampaignRecord, MemoryStore
from shared.errors import ConfigError
from shared.protocol_control import ControlClient, StatusRequest, SubmitRequest
from tests.farm.test_resume import CAMPAIGN
from tests.memory import synthetic

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def memory(tmp_path_factory: pytest.TempPathFactory) -> Path:
    db = tmp_path_factory.mktemp("dash") / "farm.duckdb"
    with MemoryStore.open(db) as mem:
        synthetic.add_object(mem, "src")
        synthetic.fill(mem, n_runs=2, fail_every=7)
        mem.put_campaign(CampaignRecord(campaign_id="X<b>", name="<script>alert(1)</script>", config={}))
    return db


def test_pages_of_a_memory(memory: Path) -> None:
    dash = Dashboard(memory)
    try:
        home = dash.page("/")
        text = home.body.decode()
        assert home.status == 200 and "C1" in text and 'href="/campaign/C1"' in text
        assert "<script>alert" not in text and "&lt;script&gt;" in text  # escaped
        assert "not asked" in text  # no coordinator given: no workers
        camp = dash.page("/campaign/C1")
        text = camp.body.decode()
        assert camp.status == 200 and "C1/src/reduced/1" in text and "Fig. 5" in text
        assert re.search(r'<img alt="[^"]*Fig. 5[^"]*" src="/campaign/C1/report/fig5_iterations.png">', text)
        fig = dash.page("/campaign/C1/report/fig5_iterations.png")
        assert fig.status == 200 and fig.content_type == "image/png" and fig.body[:4] == b"\x89PNG"
        run = dash.page("/run/C1/src/default/0")
        text = run.body.decode()
        assert run.status == 200 and "Iterations (35)" in text and "Chosen point" in text and "physics blew up" in text
    finally:
        dash.close()


@pytest.mark.parametrize("path, what", [
    ("/campaign/nope", "no campaign 'nope'"),
    ("/run/C1/src/default/99", "no run 'C1/src/default/99'"),
    ("/campaign/C1/report/..%2F..%2Fetc%2Fpasswd", "has no file"),
    ("/campaign/C1/report/farm.duckdb", "has no file"),
    ("/nothing/here", "no page"),
])
def test_unknown_things_get_a_clear_404(memory: Path, path: str, what: str) -> None:
    dash = Dashboard(memory)
    try:
        page = dash.page(path)
    finally:
        dash.close()
    assert page.status == 404 and what in page.body.decode().replace("&#x27;", "'")


def test_a_memory_not_readable_is_a_503_page_that_keeps_refreshing(tmp_path: Path) -> None:
    bad = tmp_path / "farm.duckdb"
    bad.write_bytes(b"not a duckdb file")
    dash = Dashboard(bad, refresh_s=3)
    try:
        page = dash.page("/")
    finally:
        dash.close()
    text = page.body.decode()
    assert page.status == 503 and "Memory not readable" in text and str(bad) in text
    assert '<meta http-equiv="refresh" content="3">' in text  # a live view never stops updating by itself


def test_the_server_listens_on_loopback_only(memory: Path) -> None:
    dash = Dashboard(memory)
    try:
        with pytest.raises(ConfigError, match="loopback only"):
            make_server(dash, "0.0.0.0", 0)  # noqa: S104
    finally:
        dash.close()


def get(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url, timeout=30) as r:  # noqa: S310 - loopback test server
            return r.status, r.read().decode(errors="replace")
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode(errors="replace")


@contextlib.contextmanager
def dashboard_process(farm: LocalFarm, refresh_s: float) -> Iterator[str]:
    """`farm dashboard` of ``farm``'s memory in a process of its own, on a free loopback port,
    asking ``farm``'s coordinator for the workers and refreshing its pages every ``refresh_s``;
    yields its base URL (``http://127.0.0.1:PORT/``) and stops it on exit."""
    dash = subprocess.Popen(  # noqa: S603
        [sys.executable, "-m", "bofarm", "dashboard", "--db", str(farm.db), "--port", "0", "--connect", farm.endpoint,
         "--refresh", f"{refresh_s:g}"], stderr=subprocess.PIPE, text=True, env=subprocess_env(), cwd=ROOT)
    try:
        assert dash.stderr is not None
        line = dash.stderr.readline()
        m = re.search(r"on (http://127\.0\.0\.1:\d+/)", line)
        assert m, line
        yield m.group(1)
    finally:
        stop_process(dash)  # type: ignore[arg-type]


def test_dashboard_of_a_running_farm(tmp_path: Path) -> None:
    db = tmp_path / "farm.duckdb"
    # slow enough evaluations that the page is seen between copies (the copy's load cap: a copy of
    # ~0.3 s is followed by >= 1.2 s of rest)
    with LocalFarm(db=db, workers=2, evaluator="trivial:0.5", service_kw={"live_copy_s": 0.3}) as farm:
        farm.wait_for_workers(timeout_s=90)
        with dashboard_process(farm, refresh_s=2) as base:
            with ControlClient(farm.endpoint, timeout_s=10) as c:
                cid = c.request(SubmitRequest(text=CAMPAIGN)).campaign_id
                status, home = get(base)
                assert status == 200 and "local-w0" in home and "local-w1" in home  # the workers, from the coordinator

                def evaluations() -> int:
                    st, page = get(base)
                    assert st == 200
                    m = re.search(rf'{re.escape(cid)}</a>.*?<td class="">\d+/\d+</td><td class="">(\d+)/', page, re.S)
                    return int(m.group(1)) if m else -1

                seen = [evaluations()]
                t0 = time.monotonic()
                while c.request(StatusRequest(campaign_id=cid)).campaigns[0].state != "done":
                    assert time.monotonic() - t0 < 180, seen
                    seen.append(evaluations())
                    time.sleep(0.3)
                t0 = time.monotonic()
                while evaluations() != 48 and time.monotonic() - t0 < 30:
                    time.sleep(0.2)
                seen.append(evaluations())
            assert seen[-1] == 48 and len({n for n in seen if 0 < n < 48}) >= 2, seen  # it updated as evaluations landed
            assert seen == sorted(seen), seen
            status, page = get(base + "campaign/" + cid)
            assert status == 200 and "elbow_large" in page and "elbow_small" in page and "Fig. 6" in page
            run_id = re.search(r'href="/run/([^"]+)"', page).group(1)
            status, page = get(base + "run/" + run_id)
            assert status == 200 and "Iterations (12)" in page
            assert get(base + "campaign/nope")[0] == 404
            req = urllib.request.Request(base, data=b"x", method="POST")
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(req, timeout=10)  # noqa: S310
            assert e.value.code == 405
