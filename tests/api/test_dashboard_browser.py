"""The dashboard in a real headless Chromium against uvicorn on loopback and a seeded league:
what a person sees (runs, populations with Nash weights, the heatmap, jobs, results), that it
refreshes by itself while the run goes on, and that it and the API docs (/docs, /redoc) work
offline under the API's Content-Security-Policy: the browser may reach nothing but the server."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from api.app import create_app
from league.db import open_database, write_session
from league.jobs import enqueue
from league.models import Report
from league.replays import register_replay
from league.results import Side, record_result
from sim.game import VolleyballGame
from sim.spec import HOVER_ACTION
from tests.api.conftest import serving
from workers.replay import EpisodeRecorder

CHROMIUM_ENV = "HCSP_CHROMIUM"
REQUIRE_ENV = "HCSP_REQUIRE_BROWSER"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
TIMEOUT_MS = 30_000
REFRESH_MS = 1000  # the dashboard's floor


def chromium_or_skip() -> str:
    path = os.environ.get(CHROMIUM_ENV) or shutil.which("chromium") or "/usr/bin/chromium"
    if Path(path).is_file():
        return path
    message = f"no Chromium at {path!r}: install Debian's package (apt-get install -y chromium) or set {CHROMIUM_ENV}"
    if os.environ.get(REQUIRE_ENV):
        pytest.fail(f"{REQUIRE_ENV} is set and the browser test cannot run: {message}")
    pytest.skip(message)


@pytest.fixture
def engine(sqlite_url) -> Iterator[sa.Engine]:
    """SQLite only: the page reads the same routes the other tests check on both databases."""
    engine = open_database(sqlite_url)
    yield engine
    engine.dispose()


@pytest.fixture
def replay_id(engine, league, tmp_path) -> int:
    """One real point, recorded as MCAP in the seeded run's artifact folder under the server's
    working directory (hovering drones until the ball lands)."""
    artifacts = tmp_path / "workdir" / "runs" / "hcsp-demo" / "artifacts"
    game = VolleyballGame(1, seed=0, nthread=1)
    game.reset()
    recorder = EpisodeRecorder(game, artifacts / "replays", rate=1.0, metadata={"run": "hcsp-demo"})
    files = []
    while not files:
        files = recorder.step(game.step(np.full((1, 6, 4), HOVER_ACTION)))
    game.close()
    path, meta = files[0]
    return register_replay(engine, path, artifacts, metadata=meta, duration_s=float(meta["time_s"]),
                           run_id=league.run_id)


@pytest.fixture
def reports(engine) -> list[int]:
    """Two reports: the dashboard shows the newer one's headline table."""
    ids = []
    with write_session(engine) as session:
        for k, rate in enumerate(("12.0%", "93.4%")):
            report = Report(runs=["hcsp-vs-baselines"], path=f"docs/results-{k}.md", markdown="# Results\n",
                            headline=[{"what": "hcsp against bot", "ours": rate, "decisive": "95.0%", "paper": "71%"},
                                      {"what": "hcsp's average against 5 opponents", "ours": "88.1%",
                                       "paper": "82.9%"}])
            session.add(report)
            session.flush()
            ids.append(report.id)
    return ids


@pytest.fixture
def server_url(engine, league, replay_id, reports, tmp_path) -> Iterator[str]:
    with serving(create_app(engine, token="", workdir=tmp_path / "workdir")) as url:
        yield url


@dataclass
class Visit:
    page: object  # playwright's Page
    offsite: list[str] = field(default_factory=list)  # requests for anywhere but the server, refused
    refused_by_policy: list[str] = field(default_factory=list)  # the console's CSP violations


@pytest.fixture
def visit(server_url) -> Iterator[Callable[[str], Visit]]:
    """Opens a path of the server in a fresh page that can reach nothing else (as offline)."""
    from playwright.sync_api import sync_playwright

    executable = chromium_or_skip()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)

        def open_path(path: str) -> Visit:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.set_default_timeout(TIMEOUT_MS)
            seen = Visit(page)

            def only_the_server(route) -> None:
                if route.request.url.startswith(f"{server_url}/"):
                    route.continue_()
                else:
                    seen.offsite.append(route.request.url)
                    route.abort()

            page.route("**/*", only_the_server)
            page.on("console", lambda m: "Content Security Policy" in m.text and seen.refused_by_policy.append(m.text))
            page.goto(f"{server_url}{path}")
            return seen

        yield open_path
        browser.close()


@pytest.fixture
def dashboard(visit) -> Visit:
    seen = visit(f"/?refresh_ms={REFRESH_MS}")
    seen.page.wait_for_selector("text=updated")
    return seen


@pytest.fixture
def page(dashboard):
    return dashboard.page


def test_dashboard_shows_the_league(page, league, tmp_path):
    runs = page.locator("#runs tbody").inner_text()
    assert "hcsp-demo" in runs and "running" in runs
    stage2 = page.locator(".population", has_text="Stage II PSRO")
    assert "psro_nash, iteration 2" in stage2.locator("h3").inner_text()
    rows = [r.split("\t") for r in stage2.locator("tbody").inner_text().splitlines()]
    assert [(name, weight.strip()) for _, name, weight in rows] == [
        ("hl-0", "0.200"),
        ("hl-1", "0.300"),
        ("hl-2", "0.500"),
    ]
    assert page.locator(".population", has_text="FSP baseline").count() == 1
    assert f"evaluation {league.nash_evaluation} (maxent_nash)" in page.locator("#nash-title").inner_text()
    nash = [r.split("\t") for r in page.locator("#nash-weights tbody").inner_text().splitlines()]
    assert [(name, weight.strip()) for name, weight in nash] == [("hl-0", "1.000"), ("hl-1", "0.000")]
    against = page.locator("#nash-results tbody").inner_text()
    assert "Stage II PSRO\t0.610" in against and "FSP baseline\t0.520" in against
    jobs = page.locator("#jobs tbody").inner_text()
    assert "matchup" in jobs and "40%" in jobs and "worker-1" in jobs and "train_best_response" in jobs
    results = page.locator("#results tbody").inner_text()
    assert "7 / 1 / 2" in results and "FSP baseline" in results
    row = next(r.split("\t") for r in results.splitlines() if "2 / 2 / 6" in r)
    assert row[4].startswith("30.0% [") and row[5].startswith("25.0% [")  # draws as half, decisive
    assert row[6] == "ball out: B 1"
    heatmap = page.wait_for_function(
        """() => {
            const img = document.getElementById("heatmap");
            return img.complete && img.naturalWidth > 0 && [img.naturalWidth, img.getAttribute("src")];
        }"""
    ).json_value()
    width, src = heatmap
    assert width > 200 and src.startswith(f"/populations/{league.fsp}/matrix.png")
    page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)


def test_the_dashboard_shows_the_latest_reports_headline_table(page, reports):
    page.wait_for_selector(f"#report-title >> text=report {reports[-1]}")
    rows = [r.split("\t") for r in page.locator("#report tbody").inner_text().splitlines()]
    # a row written before the decisive column existed shows a dash there
    assert rows == [["hcsp against bot", "93.4%", "95.0%", "71%"],
                    ["hcsp's average against 5 opponents", "88.1%", "–", "82.9%"]]


def test_the_replay_viewer_animates_a_point_from_its_mcap_file(page, replay_id):
    page.wait_for_selector(f"#replay-select option[value='{replay_id}']", state="attached")
    frames = page.evaluate(f"fetch('/replays/{replay_id}/frames').then((r) => r.json())")
    steps = len(frames["times_s"])
    assert steps > 10 and sorted(frames["frames"]) == ["ball", *(f"drone{k}" for k in range(6))]
    # the drawing moves on by itself: the step shown advances, on both views
    page.wait_for_function("() => Number(document.getElementById('replay-top').dataset.step) > 2")
    first = page.locator("#replay-top").get_attribute("data-step")
    page.wait_for_function(f"() => document.getElementById('replay-top').dataset.step !== '{first}'")
    assert page.locator("#replay-side").get_attribute("data-step") is not None
    assert f"of {steps}" in page.locator("#replay-time").inner_text()
    assert "point" in page.locator("#replay-events").inner_text()
    # the canvases hold the court, the team colours and the ball's orange
    colours = page.evaluate("""() => ["replay-top", "replay-side"].map((id) => {
        const c = document.getElementById(id);
        const data = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
        const seen = new Set();
        for (let k = 0; k < data.length; k += 4) {
            if (data[k + 3] > 0) seen.add(`${data[k]},${data[k + 1]},${data[k + 2]}`);
        }
        return [seen.has("255,140,0"), seen.has("217,64,47") || seen.has("51,102,217"), seen.size];
    })""")
    for ball, team, many in colours:
        assert ball and team and many > 3
    # pausing holds the frame on screen (not the next one); playing moves it again; a few times,
    # since a pause that lands between two frames is what could show a later step
    for _ in range(4):
        page.click("#replay-play")
        held = page.locator("#replay-top").get_attribute("data-step")
        page.wait_for_timeout(300)
        assert page.locator("#replay-top").get_attribute("data-step") == held
        assert page.locator("#replay-play").inner_text() == "play"
        page.click("#replay-play")
        page.wait_for_function(f"() => document.getElementById('replay-top').dataset.step !== '{held}'")


def test_the_dashboard_needs_nothing_its_policy_refuses(dashboard):
    assert dashboard.offsite == [] and dashboard.refused_by_policy == []


def test_a_refresh_interval_below_the_floor_is_raised_to_it(visit):
    page = visit("/?refresh_ms=1").page
    assert "(every 1 s)" in page.wait_for_selector("text=updated").inner_text()


def test_swagger_ui_renders_offline(visit):
    docs = visit("/docs")
    docs.page.wait_for_selector('[data-path="/matchups"]')
    assert docs.page.locator(".opblock").count() >= 20
    assert docs.offsite == [] and docs.refused_by_policy == []


def test_redoc_renders_offline(visit):
    redoc = visit("/redoc")
    redoc.page.wait_for_selector("h1:has-text('hcsp league API')")
    redoc.page.wait_for_selector("h2:has-text('Request Match')")
    assert redoc.offsite == []
    # ReDoc's footer links its logo from its own site; the policy refuses it and the page needs it not.
    assert all("redoc.ly/redoc/logo-mini.svg" in refusal for refusal in redoc.refused_by_policy)


def test_dashboard_refreshes_while_the_run_trains(page, engine, league):
    hl0, hl1, _ = league.hl
    with write_session(engine) as session:
        enqueue(session, "train_skill", {"skill": "attack"}, run_id=league.run_id)
    record_result(engine, Side(hl1), Side(hl0), seed=77, wins=9, draws=0, losses=1, key="fresh")
    page.wait_for_selector("#jobs >> text=train_skill")
    page.wait_for_selector("#results >> text=9 / 0 / 1")
