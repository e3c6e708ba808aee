"""The dashboard in a real headless Chromium against uvicorn on loopback and a seeded league:
what a person sees (runs, populations with Nash weights, the heatmap, jobs, results), and that
it refreshes by itself while the run goes on."""

from __future__ import annotations

import os
import shutil
import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa
import uvicorn

from api.app import create_app
from league.db import open_database, write_session
from league.jobs import enqueue
from league.results import Side, record_result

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
REFRESH_MS = 500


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
def server_url(engine, league) -> Iterator[str]:
    """uvicorn serving the seeded league on a free loopback port, in a thread."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    config = uvicorn.Config(create_app(engine, token=""), log_level="warning")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()


@pytest.fixture
def page(server_url):
    from playwright.sync_api import sync_playwright

    executable = chromium_or_skip()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.set_default_timeout(TIMEOUT_MS)
        page.goto(f"{server_url}/?refresh_ms={REFRESH_MS}")
        page.wait_for_selector("text=updated")
        yield page
        browser.close()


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
    heatmap = page.wait_for_function(
        """() => {
            const img = document.getElementById("heatmap");
            return img.complete && img.naturalWidth > 0 && [img.naturalWidth, img.getAttribute("src")];
        }"""
    ).json_value()
    width, src = heatmap
    assert width > 200 and src.startswith(f"/populations/{league.fsp}/matrix.png")
    page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)


def test_dashboard_refreshes_while_the_run_trains(page, engine, league):
    hl0, hl1, _ = league.hl
    with write_session(engine) as session:
        enqueue(session, "train_skill", {"skill": "attack"}, run_id=league.run_id)
    record_result(engine, Side(hl1), Side(hl0), seed=77, wins=9, draws=0, losses=1, key="fresh")
    page.wait_for_selector("#jobs >> text=train_skill")
    page.wait_for_selector("#results >> text=9 / 0 / 1")
