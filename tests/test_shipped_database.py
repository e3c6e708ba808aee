"""The shipped league database (checkpoints/league/results.db) as a user meets it, from the
repository's root: the commands that only read it (`hcsp league show`, `hcsp report` to another
file, `hcsp api` without a token) leave the file byte for byte as it is; its file locations are
relative to the repository, so exports find their checkpoints and no answer names this machine's
folders; and the dashboard's viewer plays a replay shipped beside it."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from api.bench import _free_port, _wait_healthy

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = Path("checkpoints") / "league" / "results.db"
URL = f"sqlite:///{SHIPPED}"


def _digest() -> str:
    return hashlib.sha256((ROOT / SHIPPED).read_bytes()).hexdigest()


def _siblings() -> set[str]:
    return {p.name for p in (ROOT / SHIPPED).parent.iterdir() if p.name.startswith(SHIPPED.name)}


def _hcsp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "league.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600, env={k: v for k, v in os.environ.items() if k != "HCSP_API_TOKEN"})


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=60) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


@pytest.fixture(scope="module")
def before() -> tuple[str, set[str]]:
    return _digest(), _siblings()


def test_reading_commands_leave_the_shipped_database_as_it_is(before, tmp_path):
    shown = _hcsp("league", "show", "--db", URL, "--json")
    assert shown.returncode == 0, shown.stderr
    assert json.loads(shown.stdout)["run"]["name"]
    report = _hcsp("report", "stage3-league-set-headline", "hcsp-headline", "--db", URL, "--out",
                   str(tmp_path / "results.md"))
    assert report.returncode == 0, report.stderr
    written = (tmp_path / "results.md").read_text()
    assert "stage3_league_set against paper_bot" in written and "in the database" not in report.stdout
    # the previous headline's games, played under the label hcsp, are shown by the name of its folder now
    assert "stage3_copy_average against paper_bot (hcsp-headline)" in written
    exported = _hcsp("league", "export", "sp", "--run", "baseline-sp", "--db", URL, "--out", str(tmp_path / "sp"))
    assert exported.returncode == 0, exported.stderr
    assert len(json.loads((tmp_path / "sp" / "population.json").read_text())["members"]) == 8
    assert (_digest(), _siblings()) == before


@pytest.fixture(scope="module")
def served(before) -> Iterator[str]:
    """`hcsp api` on the shipped database, from the repository's root, without a token."""
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    server = subprocess.Popen([sys.executable, "-m", "league.cli", "api", "--db", URL, "--port", str(port),
                               "--log-level", "warning"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              env={k: v for k, v in os.environ.items() if k != "HCSP_API_TOKEN"})
    try:
        _wait_healthy(base, server)
        yield base
    finally:
        server.terminate()
        server.wait(timeout=30)
    assert (_digest(), _siblings()) == before


def test_the_api_serves_it_read_only_with_relative_locations_and_a_shipped_replay(served):
    status, body = _get(f"{served}/replays?limit=1")  # the newest: the one the viewer opens on
    assert status == 200
    newest = json.loads(body)["items"][0]
    status, body = _get(f"{served}/replays/{newest['id']}/frames")
    assert status == 200, body
    frames = json.loads(body)
    assert len(frames["times_s"]) > 10 and len(frames["positions"][0]) == 7
    for route in ("/policies?limit=200", "/runs?limit=200", "/jobs?limit=200"):
        status, body = _get(served + route)
        assert status == 200 and b'"/' not in body, f"{route} answers with an absolute location"


def test_the_dashboards_viewer_plays_a_shipped_replay_in_a_browser(served):
    from playwright.sync_api import sync_playwright

    from tests.api.test_dashboard_browser import CHROMIUM_ARGS, TIMEOUT_MS, chromium_or_skip

    executable = chromium_or_skip()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 1000})
            page.set_default_timeout(TIMEOUT_MS)
            page.goto(f"{served}/")
            # the drawing moves on by itself: the step shown advances
            page.wait_for_function("() => Number(document.getElementById('replay-top').dataset.step) > 2")
            assert "of " in page.locator("#replay-time").inner_text()
        finally:
            browser.close()
