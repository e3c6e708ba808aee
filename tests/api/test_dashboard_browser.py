"""The dashboard in a real headless Chromium against uvicorn on loopback and a seeded league of
two runs: what a person sees (runs, populations grouped by run with Nash weights, the heatmap of
the latest run's largest population, the Nash evaluation of the most policies and its picker,
jobs, results, a replay playing or the reason it cannot), that no table is cut off at 1280 and
1920 px (the screenshots in docs/ come from here), that it refreshes by itself while the run goes
on, and that it and the API docs (/docs, /redoc) work offline under the API's
Content-Security-Policy: the browser may reach nothing but the server."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import sqlalchemy as sa

from api.app import create_app
from league.running.replays import register_replay
from league.store.db import open_database, write_session
from league.store.jobs import enqueue
from league.store.models import NashEvaluation, Report
from league.store.registry import add_member, create_population, create_run, record_meta_strategy, register_policy
from league.store.results import Side, record_result
from tests.api.conftest import serving
from tests.api.seed import record_point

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
SCREENSHOTS_ENV = "HCSP_WRITE_SCREENSHOTS"  # set: the screenshot test writes docs/dashboard-WIDTH.png
DOCS = Path(__file__).resolve().parents[2] / "docs"
LATER_RUN = "stage3-copy-average-vs-baselines"  # a long name, as the shipped runs have
# how points of a long match ended, as a results row of the shipped league shows them (long cells)
MANY_REASONS = {"time_limit": 225, "a:ball_landed": 154, "b:ball_landed": 14, "a:ball_out": 33, "b:ball_out": 2,
                "a:ball_in_net": 6, "a:drone_low": 6, "b:drone_low": 2, "a:drone_crossed_net": 33,
                "a:out_of_turn": 14, "a:wrong_hit": 10, "b:wrong_hit": 1}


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


@pytest.fixture(scope="module")
def point(tmp_path_factory) -> tuple[bytes, dict]:
    """One real point recorded as MCAP (hovering drones until the ball lands): its bytes and metadata."""
    return record_point(tmp_path_factory.mktemp("point"))


def _demo_replay(engine, league, tmp_path, name: str, content: bytes, meta: dict) -> int:
    """``content`` registered as a replay of the seeded run, in its artifact folder under the
    server's working directory."""
    artifacts = tmp_path / "workdir" / "runs" / "hcsp-demo" / "artifacts"
    (artifacts / "replays").mkdir(parents=True, exist_ok=True)
    path = artifacts / "replays" / name
    path.write_bytes(content)
    return register_replay(engine, path, artifacts, metadata=meta, duration_s=float(meta["time_s"]),
                           run_id=league.run_id)


@pytest.fixture
def broken_replays(engine, league, tmp_path, point) -> dict[str, int]:
    """Three replays the viewer cannot play: a file gone, a file outside the folders served, and
    a truncated recording; each older than the replay that plays."""
    content, meta = point
    ids = {"missing": _demo_replay(engine, league, tmp_path, "gone.mcap", content, meta)}
    (tmp_path / "workdir" / "runs" / "hcsp-demo" / "artifacts" / "replays" / "gone.mcap").unlink()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "away.mcap").write_bytes(content)
    with write_session(engine) as session:
        other = create_run(session, "elsewhere", {"run": {"artifacts": str(elsewhere)}}).id
    ids["outside"] = register_replay(engine, elsewhere / "away.mcap", elsewhere, metadata=meta, duration_s=1.0,
                                     run_id=other)
    ids["truncated"] = _demo_replay(engine, league, tmp_path, "cut.mcap", content[: len(content) // 2], meta)
    return ids


@pytest.fixture
def replay_id(engine, league, tmp_path, point, broken_replays) -> int:
    """The newest replay: one that plays."""
    content, meta = point
    return _demo_replay(engine, league, tmp_path, "episode-000000.mcap", content, meta)


@dataclass(frozen=True)
class LaterRun:
    run_id: int
    largest: int  # the population of two members
    bot: int  # its newest population, of one member
    evaluations: tuple[int, int]  # of three policies, then a newer one of two


@pytest.fixture
def later_run(engine, league, broken_replays) -> LaterRun:
    """A second, newer run with long names: a population of two, then a newer one of one (the
    newest population of the league); results between them; and two Nash evaluations after the
    seeded one, of three policies and then (the newest) of two."""
    with write_session(engine) as session:
        run = create_run(session, LATER_RUN, {"seed": 2})
        run.status = "running"
        ours = register_policy(session, run.id, "hcsp_copy_average:stage3-0-job8", "high_level", stage=3)
        theirs = register_policy(session, run.id, "psro_uniform:psro-uniform-0-job151", "high_level", stage=2)
        bot = register_policy(session, run.id, "bot", "high_level", stage=0)
        largest = create_population(session, run.id, "hcsp_and_psro_uniform", "psro_nash")
        add_member(session, largest.id, ours.id)
        add_member(session, largest.id, theirs.id)
        record_meta_strategy(session, largest.id, 0, "psro_nash", [0.75, 0.25])
        newest = create_population(session, run.id, "bot", "fsp")
        add_member(session, newest.id, bot.id)
        evaluations = []
        for policies in ([*league.hl], list(league.hl[:2])):
            evaluation = NashEvaluation(
                run_id=run.id,
                policy_ids=policies,
                payoff=[[0.0] * len(policies) for _ in policies],
                weights=[1.0 / len(policies)] * len(policies),
                results={str(league.stage2): {"win_rate": 0.4 + 0.1 * len(policies)}},
            )
            session.add(evaluation)
            session.flush()
            evaluations.append(evaluation.id)
        ids = LaterRun(run.id, largest.id, newest.id, tuple(evaluations))
    games = [(ours.id, bot.id, (19, 225, 256)), (bot.id, ours.id, (256, 225, 19)),
             (ours.id, theirs.id, (447, 0, 53)), (theirs.id, ours.id, (60, 0, 440))]
    for seed, (a, b, (w, d, l)) in enumerate(games):
        record_result(engine, Side(a), Side(b), seed=seed, wins=w, draws=d, losses=l, run_id=ids.run_id,
                      key=f"later-{seed}", fault_counts=MANY_REASONS)
    return ids


@pytest.fixture
def reports(engine) -> list[int]:
    """Two reports: the dashboard shows the newer one's headline table."""
    ids = []
    with write_session(engine) as session:
        for k, rate in enumerate(("12.0%", "93.4%")):
            report = Report(runs=["hcsp-vs-baselines", "stage3-vs-stage2", "stage3-copy-average-vs-stage2",
                                  "stage3-copy-average-vs-baselines", "nash-averaging", "ablation-reallocation"],
                            path=f"docs/results-{k}.md", markdown="# Results\n",
                            headline=[{"what": "hcsp against bot", "ours": rate, "decisive": "95.0%", "paper": "71%"},
                                      {"what": "hcsp's average against 5 opponents", "ours": "88.1%",
                                       "paper": "82.9%"},
                                      {"what": "hcsp against paper_bot (hcsp-vs-baselines)", "ours": "91.9%",
                                       "decisive": "91.9%", "paper": "71%"}])
            session.add(report)
            session.flush()
            ids.append(report.id)
    return ids


@pytest.fixture
def server_url(engine, league, replay_id, later_run, reports, tmp_path) -> Iterator[str]:
    with serving(create_app(engine, token="", workdir=tmp_path / "workdir")) as url:
        yield url


@dataclass
class Visit:
    page: object  # playwright's Page
    offsite: list[str] = field(default_factory=list)  # requests for anywhere but the server, refused
    refused_by_policy: list[str] = field(default_factory=list)  # the console's CSP violations
    console_errors: list[str] = field(default_factory=list)  # the console's errors, and answers of 400 or more


@contextmanager
def browser_visits(server_url: str) -> Iterator[Callable[..., Visit]]:
    """Opens a path of the server in a fresh page that can reach nothing else (as offline)."""
    from playwright.sync_api import sync_playwright

    executable = chromium_or_skip()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, args=CHROMIUM_ARGS, headless=True)

        def open_path(path: str, width: int = 1400) -> Visit:
            page = browser.new_page(viewport={"width": width, "height": 1000})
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
            page.on("console", lambda m: m.type == "error" and seen.console_errors.append(m.text))
            page.on("response", lambda r: r.status >= 400 and seen.console_errors.append(f"{r.status} {r.url}"))
            page.goto(f"{server_url}{path}")
            return seen

        yield open_path
        browser.close()


@pytest.fixture
def visit(server_url) -> Iterator[Callable[..., Visit]]:
    with browser_visits(server_url) as open_path:
        yield open_path


@pytest.fixture
def visit_empty(tmp_path) -> Iterator[Visit]:
    """The dashboard of a database with nothing in it yet."""
    empty = open_database(f"sqlite:///{tmp_path / 'empty.db'}")
    try:
        with serving(create_app(empty, token="", workdir=tmp_path)) as url, browser_visits(url) as open_path:
            yield open_path(f"/?refresh_ms={REFRESH_MS}")
    finally:
        empty.dispose()


@pytest.fixture
def dashboard(visit) -> Visit:
    seen = visit(f"/?refresh_ms={REFRESH_MS}")
    seen.page.wait_for_selector("text=updated")
    return seen


@pytest.fixture
def page(dashboard):
    return dashboard.page


def _heatmap(page) -> tuple[int, str]:
    """The heatmap on screen once loaded: its natural width and its source."""
    return tuple(page.wait_for_function(
        """() => {
            const img = document.getElementById("heatmap");
            return img.complete && img.naturalWidth > 0 && [img.naturalWidth, img.getAttribute("src")];
        }"""
    ).json_value())


def _rows(page, selector: str) -> list[list[str]]:
    return [r.split("\t") for r in page.locator(selector).inner_text().splitlines()]


def test_dashboard_shows_the_league(page, league, later_run, tmp_path):
    runs = page.locator("#runs tbody").inner_text()
    assert "hcsp-demo" in runs and "running" in runs and LATER_RUN in runs
    page.click(f".run-group[data-run-id='{league.run_id}'] > summary")  # an older run's group starts folded
    stage2 = page.locator(".population", has_text="Stage II PSRO")
    assert stage2.locator("h3").inner_text() == "hcsp-demo / Stage II PSRO (psro_nash, iteration 2)"
    rows = _rows(stage2, "tbody")
    assert [(name, weight.strip()) for _, name, weight in rows] == [
        ("hl-0", "0.200"),
        ("hl-1", "0.300"),
        ("hl-2", "0.500"),
    ]
    assert page.locator(".population", has_text="hcsp-demo / FSP baseline").count() == 1
    jobs = page.locator("#jobs tbody").inner_text()
    assert "matchup" in jobs and "40%" in jobs and "worker-1" in jobs and "train_best_response" in jobs
    results = page.locator("#results tbody").inner_text()
    assert "7 / 1 / 2" in results and "FSP baseline" in results
    row = next(r.split("\t") for r in results.splitlines() if "2 / 2 / 6" in r)
    assert row[4].startswith("30.0% [") and row[5].startswith("25.0% [")  # draws as half, decisive
    assert row[6] == "ball out: B 1"
    width, _ = _heatmap(page)
    assert width > 200
    page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)


def test_a_job_s_pace_shows_and_a_silent_job_and_its_run_show_as_dead(engine, league, later_run, page):
    """The heartbeat's steps per second and time left reach the jobs table; a running job silent for
    longer than its run's stale limit, and that run, carry a "dead" badge after the next refresh."""
    from datetime import timedelta

    from league.store.jobs import heartbeat
    from league.store.models import Job, utcnow

    heartbeat(engine, league.running_job, "worker-1", progress=0.4, steps=51_200, steps_per_s=3803.2, eta_s=420)
    with write_session(engine) as session:
        silent = enqueue(session, "train_flat", {}, run_id=later_run.run_id)
        silent.state, silent.worker, silent.progress = "running", "gone", 0.3
        silent.claimed_at = silent.heartbeat_at = utcnow() - timedelta(hours=3)
        session.get(Job, league.queued_job).created_at = utcnow() - timedelta(hours=3)
        silent_id = silent.id
    page.wait_for_function("() => document.querySelector('#jobs tbody').textContent.includes('gone')")  # refreshed
    rows = {r[0]: r for r in _rows(page, "#jobs tbody")}
    assert rows[str(league.running_job)][4:6] == ["3,803", "7 min"] and "dead" not in rows[str(league.running_job)][2]
    assert rows[str(silent_id)][2] == "running dead" and rows[str(silent_id)][6] == "3.0 h ago"
    runs = {r[1]: r for r in _rows(page, "#runs tbody")}
    assert runs[LATER_RUN][2] == "running dead" and runs["hcsp-demo"][2] == "running"  # its job is fresh


def test_populations_are_grouped_by_run_newest_first_each_named_with_its_run(page, league, later_run):
    groups = page.locator(".run-group")
    assert [groups.nth(k).get_attribute("data-run-id") for k in range(groups.count())] == [
        str(later_run.run_id), str(league.run_id)  # the run "elsewhere" has no population: no group
    ]
    summary = groups.nth(0).locator("summary").inner_text()
    assert summary == f"run {later_run.run_id}: {LATER_RUN} running, 2 populations"
    assert page.evaluate("() => [...document.querySelectorAll('.run-group')].map((g) => g.open)") == [True, False]
    titles = page.locator(f".run-group[data-run-id='{later_run.run_id}'] .population h3").all_inner_texts()
    assert titles == [f"{LATER_RUN} / hcsp_and_psro_uniform (psro_nash, iteration 0)",
                      f"{LATER_RUN} / bot (no meta-strategy yet)"]
    # the matrix's picker lists each run's populations under its heading, leaving out those of one
    # member (a 1x1 square): the later run's bot
    options = page.evaluate("""() => [...document.querySelectorAll('#matrix-population optgroup')].map(
        (g) => [g.label, [...g.querySelectorAll('option')].map((o) => o.textContent)])""")
    assert options == [
        [f"run {later_run.run_id}: {LATER_RUN}", ["hcsp_and_psro_uniform (2)"]],
        [f"run {league.run_id}: hcsp-demo", ["Stage II PSRO (3)", "FSP baseline (2)"]],
    ]
    # a group a person opens stays open through the refreshes
    page.click(f".run-group[data-run-id='{league.run_id}'] > summary")
    page.wait_for_timeout(2.5 * REFRESH_MS)
    assert page.evaluate("() => [...document.querySelectorAll('.run-group')].map((g) => g.open)") == [True, True]


@pytest.fixture
def experiment_run(engine, league, later_run) -> int:
    """The newest run: an experiment, whose population (the largest of all) is a copy of policies
    that never played each other in it."""
    with write_session(engine) as session:
        run = create_run(session, "hcsp-headline", {"experiment": {"kind": "head_to_head"}})
        population = create_population(session, run.id, "copies", "fsp")
        for k in range(4):
            add_member(session, population.id, register_policy(session, run.id, f"copy-{k}", "high_level").id)
        return population.id


def test_the_matrix_opens_on_the_largest_population_of_the_latest_run(experiment_run, page, later_run, league):
    # not the newest population (the one-member "bot"), nor the largest of all (Stage II, of an older
    # run), nor the newest run's when that run is an experiment
    assert page.locator("#matrix-population").input_value() == str(later_run.largest)
    width, src = _heatmap(page)
    assert width > 200 and src.startswith(f"/populations/{later_run.largest}/matrix.png")
    assert page.locator("#matrix-note").inner_text().startswith(f"{LATER_RUN} / hcsp_and_psro_uniform: 2")
    page.select_option("#matrix-population", str(league.stage2))
    page.wait_for_function(f"""() => (document.getElementById("heatmap").getAttribute("src") || "")
        .startsWith("/populations/{league.stage2}/matrix.png")""")
    page.wait_for_timeout(2.5 * REFRESH_MS)  # a choice stays through the refreshes
    assert page.locator("#matrix-population").input_value() == str(league.stage2)


def test_nash_shows_the_newest_evaluation_of_the_most_policies_and_picks_any(page, league, later_run):
    three, newest = later_run.evaluations
    options = page.evaluate("() => [...document.querySelectorAll('#nash-evaluation option')].map((o) => o.value)")
    assert options == [str(newest), str(three), str(league.nash_evaluation)]  # every one, newest first
    assert page.locator("#nash-evaluation").input_value() == str(three)
    assert page.locator("#nash-title").inner_text().startswith(
        f"evaluation {three} (maxent_nash) of run {later_run.run_id}: {LATER_RUN}, 3 policies")
    assert [(n, w.strip()) for n, w in _rows(page, "#nash-weights tbody")] == [
        ("hl-0", "0.333"), ("hl-1", "0.333"), ("hl-2", "0.333")]
    assert _rows(page, "#nash-results tbody") == [["hcsp-demo / Stage II PSRO", "70.0%"]]
    page.select_option("#nash-evaluation", str(league.nash_evaluation))
    page.wait_for_selector(f"#nash-title >> text=evaluation {league.nash_evaluation} (maxent_nash)")
    assert [(n, w.strip()) for n, w in _rows(page, "#nash-weights tbody")] == [("hl-0", "1.000"), ("hl-1", "0.000")]
    against = page.locator("#nash-results tbody").inner_text()
    assert "hcsp-demo / Stage II PSRO\t61.0%" in against and "hcsp-demo / FSP baseline\t52.0%" in against
    page.wait_for_timeout(2.5 * REFRESH_MS)
    assert page.locator("#nash-evaluation").input_value() == str(league.nash_evaluation)


@pytest.mark.parametrize(
    ("which", "status", "reason"),
    [
        ("missing", 404, "replay {id}'s file is missing from its artifact directory"),
        ("outside", 404, "replay {id}'s file lies outside the directories this API serves"),
        ("truncated", 422, "replay {id}'s file cut.mcap is not a readable hcsp MCAP replay (truncated or corrupted): "),
    ],
)
def test_the_replay_viewer_says_why_a_replay_cannot_be_shown(page, broken_replays, replay_id, tmp_path, which,
                                                             status, reason):
    page.wait_for_function("() => Number(document.getElementById('replay-top').dataset.step) >= 0")
    replay = broken_replays[which]
    page.select_option("#replay-select", str(replay))
    shown = page.wait_for_selector("#replay-reason:not([hidden])").inner_text()
    assert shown.startswith(f"replay cannot be shown: {reason.format(id=replay)}")
    assert str(tmp_path) not in shown
    assert page.locator("#replay-time").inner_text() == f"replay {replay}: HTTP {status}"
    assert page.locator(".views").is_hidden() and page.locator("#replay-top").get_attribute("data-step") is None
    page.select_option("#replay-select", str(replay_id))  # the one that plays plays again
    page.wait_for_function("() => Number(document.getElementById('replay-top').dataset.step) >= 0")
    assert page.locator("#replay-reason").is_hidden() and page.locator(".views").is_visible()


OVERFLOWS = """() => {
    const cut = (e) => e.scrollWidth > e.clientWidth;
    const wrappers = [...document.querySelectorAll("table")].map((t) => t.parentElement);
    return [...new Set([document.documentElement, ...document.querySelectorAll("section"), ...wrappers])]
        .filter(cut).map((e) => `${e.tagName}#${e.id}.${e.className}: ${e.scrollWidth} > ${e.clientWidth}`);
}"""


@pytest.mark.parametrize("width", [1280, 1920])
def test_no_table_is_cut_off_and_a_screenshot_shows_it(visit, later_run, width, tmp_path):
    page = visit(f"/?refresh_ms={REFRESH_MS}", width=width).page
    page.wait_for_selector("text=updated")
    page.wait_for_function("() => Number(document.getElementById('replay-top').dataset.step) > 10")
    _heatmap(page)
    page.click("#replay-play")  # hold one frame for the picture
    assert page.evaluate(OVERFLOWS) == []
    # the long cells wrap inside their table rather than widen it
    text, lines = page.evaluate("""() => {
        const row = [...document.querySelectorAll("#results tbody tr")]
            .find((r) => r.textContent.includes("19 / 225 / 256"));
        const range = document.createRange();
        range.selectNodeContents(row.cells[6]);
        return [row.cells[6].textContent, range.getClientRects().length];
    }""")  # in one go: a refresh replaces the rows
    assert text.startswith("time limit 225; ball landed: A 154, B 14;") and lines >= 2
    out = DOCS if os.environ.get(SCREENSHOTS_ENV) else tmp_path
    page.screenshot(path=str(out / f"dashboard-{width}.png"), full_page=True)


def test_the_dashboard_shows_the_latest_reports_headline_table(page, reports):
    page.wait_for_selector(f"#report-title >> text=report {reports[-1]}")
    rows = [r.split("\t") for r in page.locator("#report tbody").inner_text().splitlines()]
    # the report's first run's rows lead, marked; a row written before the decisive column existed
    # shows a dash there
    assert rows == [["hcsp against paper_bot", "91.9%", "91.9%", "71%"],
                    ["hcsp against bot", "95.0%", "93.4%", "71%"],
                    ["hcsp's average against 5 opponents", "–", "88.1%", "82.9%"]]
    assert page.locator("#report tbody tr.headline").count() == 1
    assert "of 6 runs; first, the headline (hcsp-vs-baselines)" in page.locator("#report-title").inner_text()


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


def test_the_viewer_names_the_teams_seeks_and_offers_the_file(page, replay_id):
    """A legend of the team colours and drone numbers; the seek bar holds the point at the step
    chosen (and play goes on from there); the download link is the replay's file."""
    page.wait_for_function("() => Number(document.getElementById('replay-top').dataset.step) > 2")
    frames = page.evaluate(f"fetch('/replays/{replay_id}/frames').then((r) => r.json())")
    teams = frames["teams"]
    legend = page.locator("#replay-legend").inner_text()
    for team in (0, 1):
        drones = ", ".join(str(d) for d, t in enumerate(teams) if t == team)
        assert f"team {team}: drones {drones}" in legend
    assert "the ball, with its last" in legend
    link = page.locator("#replay-download")
    assert link.get_attribute("href") == f"/replays/{replay_id}/file"
    downloaded = page.evaluate("(href) => fetch(href).then((r) => r.arrayBuffer()).then((b) => b.byteLength)",
                               link.get_attribute("href"))
    assert downloaded > 1000
    seek = page.locator("#replay-seek")
    assert int(seek.get_attribute("max")) == len(frames["times_s"]) - 1
    target = len(frames["times_s"]) // 3
    seek.evaluate(f"(s) => {{ s.value = '{target}'; s.dispatchEvent(new Event('input')); }}")
    page.wait_for_function(f"() => document.getElementById('replay-top').dataset.step === '{target}'")
    page.wait_for_timeout(300)
    assert page.locator("#replay-top").get_attribute("data-step") == str(target)  # held there
    assert page.locator("#replay-play").inner_text() == "play"
    page.click("#replay-play")
    page.wait_for_function(f"() => Number(document.getElementById('replay-top').dataset.step) > {target}")


def test_an_empty_league_says_what_to_run_and_shows_nothing_broken(visit_empty):
    page = visit_empty.page
    page.wait_for_selector("text=updated")
    assert "hcsp league run presets/quickstart.toml" in page.locator("#runs tbody").inner_text()
    assert "no report yet" in page.locator("#report-title").inner_text()
    assert page.locator("#heatmap").is_hidden() and page.locator("#replay-play").is_hidden()
    assert page.locator("#replay-seek").is_hidden() and page.locator("#replay-download").is_hidden()
    assert visit_empty.offsite == [] and visit_empty.refused_by_policy == [] and visit_empty.console_errors == []


@pytest.mark.parametrize("width", [1280, 1920])
def test_a_user_walks_from_the_overview_to_a_run_a_population_and_a_policy(visit, league, later_run, width,
                                                                            tmp_path):
    """Each page has its own URL, and links lead from one to the next: the runs page, a run (its
    populations, jobs and replays), a population (its members and matrix), a policy (its lineage
    and results). No page meets a console error; each is photographed at both widths."""
    seen = visit(f"/?refresh_ms={REFRESH_MS}", width=width)
    page = seen.page
    out = DOCS if os.environ.get(SCREENSHOTS_ENV) else tmp_path
    page.wait_for_selector("text=updated")
    page.click("nav >> text=runs")
    page.wait_for_selector("#page-view h2 >> text=/^Runs$/")
    assert page.url.endswith("#/runs") and page.locator("#overview").is_hidden()
    assert LATER_RUN in page.locator("#page-view").inner_text()
    page.screenshot(path=str(out / f"dashboard-runs-{width}.png"), full_page=True)
    page.click(f"#page-view >> a[href='#/runs/{league.run_id}']")
    page.wait_for_selector(f"#page-view >> text=Run {league.run_id}: hcsp-demo")
    view = page.locator("#page-view").inner_text()
    assert "Stage II PSRO" in view and "matchup" in view and "40%" in view and "MCAP" in view
    page.screenshot(path=str(out / f"dashboard-run-{width}.png"), full_page=True)
    page.click("#page-view >> text=Stage II PSRO")
    page.wait_for_selector("#page-view h2 >> text=/^Members$/")
    page.wait_for_function("() => document.getElementById('page-heatmap').naturalWidth > 100")
    assert [r[1] for r in _rows(page, "#page-view .table-wrap tbody")] == ["hl-0", "hl-1", "hl-2"]
    page.screenshot(path=str(out / f"dashboard-population-{width}.png"), full_page=True)
    page.click("#page-view >> a:text-is('hl-2')")
    page.wait_for_selector("#page-view h2 >> text=/^Policy \\d+: hl-2$/")
    view = page.locator("#page-view").inner_text()
    assert "hl-1 ← hl-0" in view and "2 / 2 / 6" in view  # its lineage, and its results
    page.screenshot(path=str(out / f"dashboard-policy-{width}.png"), full_page=True)
    assert seen.console_errors == []
    page.goto(page.url.split("#")[0] + "#/policies/999999")  # a page of nothing says so
    page.wait_for_selector("#page-view h2 >> text=/^Not found$/")
    assert "/policies/999999: HTTP 404" in page.locator("#page-view").inner_text()
    page.go_back()
    page.click("nav >> text=overview")
    page.wait_for_selector("#overview >> text=Results report")
    # the only errors: the API's 404s for that page (each refresh of it asks again) as the browser logs them
    asked = [e for e in seen.console_errors if e.endswith("/policies/999999")]
    logged = [e for e in seen.console_errors if e.startswith("Failed to load resource") and "404" in e]
    assert asked and len(logged) <= len(asked) and len(asked) + len(logged) == len(seen.console_errors), \
        seen.console_errors
    assert page.locator("#page-view").is_hidden() and seen.offsite == []


def test_the_dashboard_needs_nothing_its_policy_refuses_and_meets_no_error(dashboard):
    dashboard.page.wait_for_timeout(2.5 * REFRESH_MS)  # a few refreshes
    assert dashboard.offsite == [] and dashboard.refused_by_policy == [] and dashboard.console_errors == []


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
