"""The read side: each route answers what the seeded league holds, lists page by cursor, and bad
ids and parameters are refused with the id or parameter named."""

from __future__ import annotations

import pytest

from api.pagination import MAX_LIMIT
from league.store.db import write_session
from league.store.models import ExploitabilityEvaluation
from league.store.registry import register_policy
from tests.api.seed import STAGE2_WEIGHTS


def test_runs_list_and_show(client, league):
    page = client.get("/runs").json()
    assert [(r["id"], r["name"], r["status"]) for r in page["items"]] == [(league.run_id, "hcsp-demo", "running")]
    assert page["next_cursor"] is None
    assert client.get(f"/runs/{league.run_id}").json()["config"] == {"seed": 1}


def test_populations_carry_members_and_current_meta_strategy_weights(client, league):
    populations = {p["name"]: p for p in client.get("/populations").json()["items"]}
    stage2 = populations["Stage II PSRO"]
    assert [m["policy_name"] for m in stage2["members"]] == ["hl-0", "hl-1", "hl-2"]
    assert [m["weight"] for m in stage2["members"]] == STAGE2_WEIGHTS
    assert stage2["meta_strategy"]["iteration"] == 2
    assert client.get(f"/populations/{league.fsp}").json()["meta_strategy"]["solver"] == "fsp"


def test_meta_strategies_by_iteration_latest_first(client, league):
    page = client.get(f"/populations/{league.stage2}/meta-strategies").json()
    assert [(s["iteration"], s["weights"]) for s in page["items"]] == [(2, STAGE2_WEIGHTS), (1, [0.5, 0.5]), (0, [1.0])]
    one = client.get(f"/populations/{league.stage2}/meta-strategies", params={"iteration": 1}).json()
    assert [s["policy_ids"] for s in one["items"]] == [list(league.hl[:2])]


@pytest.mark.parametrize(
    ("params", "names"),
    [
        ({"kind": "skill"}, ["serve-v2", "serve-v1"]),
        ({"kind": "high_level", "stage": 2}, ["hl-2", "hl-1", "hl-0"]),
        ({"skill": "serve", "stage": 3}, ["serve-v2"]),
        ({"role": "FirstPass"}, ["serve-v2", "serve-v1"]),
        ({"role": "Att"}, []),
    ],
)
def test_policy_filters(client, params, names):
    assert [p["name"] for p in client.get("/policies", params=params).json()["items"]] == names


def test_policy_lineage_runs_parent_first(client, league):
    hl0, hl1, hl2 = league.hl
    detail = client.get(f"/policies/{hl2}").json()
    assert detail["parent_id"] == hl1
    assert [(p["id"], p["name"]) for p in detail["lineage"]] == [(hl1, "hl-1"), (hl0, "hl-0")]
    assert client.get(f"/policies/{hl0}").json()["lineage"] == []


def test_skill_pool_versions(client, league):
    versions = client.get(f"/runs/{league.run_id}/skill-pool").json()["items"]
    assert [v["version"] for v in versions] == [2, 1]
    entries = [(e["option"], e["policy_id"]) for e in versions[0]["entries"]]
    assert entries == [(0, league.serve_v1), (1, league.serve_v2)]


def test_jobs_by_state_with_progress(client, league):
    running = client.get("/jobs", params={"state": "running"}).json()["items"]
    assert [(j["id"], j["kind"], j["progress"], j["worker"]) for j in running] == [
        (league.running_job, "matchup", 0.4, "worker-1")
    ]
    both = client.get("/jobs", params=[("state", "running"), ("state", "queued")]).json()["items"]
    assert [j["id"] for j in both] == [league.queued_job, league.running_job]
    assert client.get("/jobs", params={"state": "done"}).json()["items"] == []
    assert client.get(f"/jobs/{league.queued_job}").json()["state"] == "queued"


def test_a_running_job_silent_past_its_run_s_stale_limit_is_shown_dead_and_so_is_its_run(client, engine, league):
    from datetime import timedelta

    from league.store.db import write_session
    from league.store.models import Job, Run, utcnow

    fresh = client.get(f"/jobs/{league.running_job}").json()
    assert fresh["stale"] is False and 0 <= fresh["heartbeat_age_s"] < 60
    assert client.get(f"/jobs/{league.queued_job}").json()["heartbeat_age_s"] is None  # only a running job ages
    run = client.get(f"/runs/{league.run_id}").json()
    assert run["status"] == "running" and run["stale"] is False and run["last_heartbeat_at"] is not None
    with write_session(engine) as s:  # silent for 100 s: dead under the default 60 s, alive under a run's 300 s
        s.get(Job, league.running_job).heartbeat_at = utcnow() - timedelta(seconds=100)
        s.get(Job, league.queued_job).created_at = utcnow() - timedelta(seconds=100)
    dead = client.get("/jobs", params={"state": "running"}).json()["items"][0]
    assert dead["stale"] is True and dead["heartbeat_age_s"] == pytest.approx(100, abs=5)
    assert client.get(f"/runs/{league.run_id}").json()["stale"] is True
    assert [r["stale"] for r in client.get("/runs").json()["items"] if r["id"] == league.run_id] == [True]
    with write_session(engine) as s:
        run_row = s.get(Run, league.run_id)
        run_row.config = {**run_row.config, "jobs": {"stale_s": 300}}
    assert client.get(f"/jobs/{league.running_job}").json()["stale"] is False
    assert client.get(f"/runs/{league.run_id}").json()["stale"] is False


def test_results_newest_first_with_side_names(client, league):
    items = client.get("/results").json()["items"]
    assert [(r["side_a"]["name"], r["side_b"]["name"], r["wins"], r["draws"], r["losses"]) for r in items] == [
        ("FSP baseline", "hl-2", 4, 0, 6),
        ("hl-0", "hl-2", 2, 2, 6),
        ("hl-1", "hl-0", 3, 0, 7),
        ("hl-0", "hl-1", 7, 1, 2),
    ]
    assert items[0]["side_a"]["weights"] == [0.5, 0.5]
    assert items[1]["fault_counts"] == {"b:ball_out": 1}
    assert items[1]["point_ends"] == {"ball_out": {"b": 1}}
    assert items[1]["win_rate"] == pytest.approx(0.3) and items[1]["decisive_rate"] == pytest.approx(0.25)
    low, high = items[1]["decisive_ci95"]
    assert low < 0.25 < high and items[1]["ci95"][0] < 0.3 < items[1]["ci95"][1]


def test_a_matchup_merges_both_seatings_from_policy_as_point_of_view(client, league):
    both = client.get("/matchup", params={"a": league.hl[0], "b": league.hl[1]}).json()
    # hl-0 vs hl-1: 7 / 1 / 2, and hl-1 vs hl-0: 3 / 0 / 7, seen from hl-0: 14 / 1 / 5
    assert (both["results"], both["wins"], both["draws"], both["losses"]) == (2, 14, 1, 5)
    assert both["a"]["name"] == "hl-0" and both["b"]["name"] == "hl-1"
    assert both["point_ends"] == {"ball_out": {"a": 1, "b": 1}}  # each seating's side B lost one point out
    assert both["win_rate"] == pytest.approx(14.5 / 20) and both["decisive_rate"] == pytest.approx(14 / 19)
    mirrored = client.get("/matchup", params={"a": league.hl[1], "b": league.hl[0]}).json()
    assert (mirrored["wins"], mirrored["losses"]) == (5, 14)
    unplayed = client.get("/matchup", params={"a": league.hl[1], "b": league.hl[2]}).json()
    assert unplayed["episodes"] == 0 and unplayed["win_rate"] is None and unplayed["decisive_rate"] == 0.5
    same = client.get("/matchup", params={"a": league.hl[1], "b": league.hl[1]})
    assert same.status_code == 422 and "a = b" in same.text, same.text
    missing = client.get("/matchup", params={"a": league.hl[1], "b": 99999})
    assert missing.status_code == 404 and "99999" in missing.text
    with_hl1 = client.get("/results", params={"policy_id": league.hl[1]}).json()["items"]
    assert len(with_hl1) == 2


def test_nash_evaluations(client, league):
    (evaluation,) = client.get("/nash-evaluations").json()["items"]
    assert evaluation["policy_ids"] == list(league.hl[:2])
    assert evaluation["weights"] == [1.0, 0.0]
    assert evaluation["results"][str(league.stage2)] == {"win_rate": 0.61}
    assert client.get(f"/nash-evaluations/{league.nash_evaluation}").json()["id"] == league.nash_evaluation


def test_exploitability_evaluations(client, engine, league):
    results = {"target": "population.json", "kinds": {"shipped": {"decisive_rate_mean": 0.085, "seeds": []}},
               "mirror": {"rally": {"a_serve_won_share": 0.95}}, "complete": False}
    with write_session(engine) as session:
        row = ExploitabilityEvaluation(run_id=league.run_id, target="population.json", config={"seeds": 3},
                                       results=results)
        session.add(row)
        session.flush()
        evaluation_id = row.id
    (listed,) = client.get("/exploitability-evaluations", params={"run_id": league.run_id}).json()["items"]
    assert listed["id"] == evaluation_id and listed["results"] == results and listed["finished_at"] is None
    assert client.get(f"/exploitability-evaluations/{evaluation_id}").json()["config"] == {"seeds": 3}
    assert client.get("/exploitability-evaluations", params={"run_id": league.run_id + 1}).json()["items"] == []
    assert {p["league_role"] for p in client.get("/policies").json()["items"]} == {None}


def test_cursor_walks_every_policy_once(client, engine, league):
    with write_session(engine) as session:
        for k in range(12):
            register_policy(session, league.run_id, f"extra-{k}", "flat")
    seen, cursor, pages = [], None, 0
    while True:
        params = {"limit": 5, **({"cursor": cursor} if cursor is not None else {})}
        page = client.get("/policies", params=params).json()
        seen += [p["id"] for p in page["items"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert pages == 4  # 17 policies in pages of 5
    assert seen == sorted(seen, reverse=True) and len(set(seen)) == 17


@pytest.mark.parametrize(
    "path",
    [
        "/runs/999",
        "/policies/999",
        "/populations/999",
        "/populations/999/meta-strategies",
        "/populations/999/matrix",
        "/jobs/999",
        "/nash-evaluations/999",
        "/exploitability-evaluations/999",
        "/runs/999/skill-pool",
    ],
)
def test_unknown_ids_are_404_naming_the_id(client, path):
    response = client.get(path)
    assert response.status_code == 404
    assert "999" in response.json()["detail"]


@pytest.mark.parametrize(
    ("path", "params", "parameter"),
    [
        ("/policies", {"limit": MAX_LIMIT + 1}, "limit"),
        ("/jobs", {"limit": 0}, "limit"),
        ("/policies", {"kind": "wizard"}, "kind"),
        ("/jobs", {"state": "sleeping"}, "state"),
        ("/runs", {"cursor": "abc"}, "cursor"),
        ("/policies", {"skill": "no spaces/please"}, "skill"),
        ("/matrix", {}, "policy_ids"),
        ("/policies/0", {}, "policy_id"),
    ],
)
def test_bad_parameters_are_422_naming_the_parameter(client, path, params, parameter):
    response = client.get(path, params=params)
    assert response.status_code == 422
    body = response.json()
    assert parameter in body["message"]
    assert any(parameter in error["loc"] for error in body["detail"])


def test_a_page_over_the_maximum_is_refused_not_honoured(client, engine, league):
    with write_session(engine) as session:
        for k in range(MAX_LIMIT + 5):
            register_policy(session, league.run_id, f"bulk-{k}", "flat")
    assert client.get("/policies", params={"limit": MAX_LIMIT + 1}).status_code == 422
    assert len(client.get("/policies", params={"limit": MAX_LIMIT}).json()["items"]) == MAX_LIMIT


def test_reports_list_newest_first_and_is_empty_before_the_first(client, engine):
    from league.store.db import write_session
    from league.store.models import Report

    assert client.get("/reports").json() == {"items": [], "limit": 50, "next_cursor": None}
    assert client.get("/reports/latest").status_code == 404
    with write_session(engine) as s:
        for k in range(3):
            s.add(Report(runs=[f"run-{k}"], path=f"docs/r{k}.md", markdown="# Results\n",
                         headline=[{"what": "hcsp against bot", "ours": f"{90 + k}.0%", "paper": "71%"}]))
    page = client.get("/reports", params={"limit": 2}).json()
    assert [r["runs"] for r in page["items"]] == [["run-2"], ["run-1"]] and page["next_cursor"] is not None
    assert page["items"][0] == client.get("/reports/latest").json()
