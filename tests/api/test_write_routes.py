"""The routes that queue work: disabled (403) with no token configured, refused with a wrong or missing
token, and otherwise a 202 with the id of a job in league's queue, of the kind and payload the
Coordinator plays, under the run of what it names."""

from __future__ import annotations

import pytest

from league.running.requests import MATCHUP_JOB, NASH_AVERAGE_JOB, REQUEST_PRIORITY
from league.store.db import read_session, write_session
from league.store.models import Job
from league.store.registry import create_run, register_policy
from tests.api.conftest import TOKEN

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SEEDED_JOBS = 2


def matchup(league) -> dict:
    return {"a": league.hl[0], "b": league.hl[2], "episodes": 64, "seed": 5}


def nash(league) -> dict:
    return {"population_id": league.stage2}


def job_count(engine) -> int:
    with read_session(engine) as session:
        return session.query(Job).count()


@pytest.mark.parametrize("path", ["/matchups", "/nash-evaluations"])
def test_without_a_configured_token_the_write_routes_are_disabled(client, engine, league, path):
    body = matchup(league) if path == "/matchups" else nash(league)
    for headers in ({}, AUTH, {"Authorization": "Bearer "}):
        response = client.post(path, json=body, headers=headers)
        assert response.status_code == 403
        detail = response.json()["detail"]
        assert "write routes are disabled" in detail and "HCSP_API_TOKEN" in detail
    assert job_count(engine) == SEEDED_JOBS


@pytest.mark.parametrize(
    "headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}, {"Authorization": TOKEN}]
)
def test_a_missing_or_wrong_token_is_401(guarded_client, engine, league, headers):
    response = guarded_client.post("/matchups", json=matchup(league), headers=headers)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    assert job_count(engine) == SEEDED_JOBS


def test_a_matchup_request_is_queued_as_the_coordinators_matchup_job(guarded_client, engine, league):
    response = guarded_client.post("/matchups", json=matchup(league), headers=AUTH)
    assert response.status_code == 202
    accepted = response.json()
    assert (accepted["kind"], accepted["state"]) == (MATCHUP_JOB, "queued")
    assert response.headers["location"] == accepted["url"] == f"/jobs/{accepted['job_id']}"
    with read_session(engine) as session:
        job = session.get(Job, accepted["job_id"])
        assert (job.run_id, job.priority) == (league.run_id, REQUEST_PRIORITY)
        assert job.payload == {"a": league.hl[0], "b": league.hl[2], "episodes": 64, "seed": 5}
    assert guarded_client.get(accepted["url"]).json()["state"] == "queued"


def test_a_nash_evaluation_request_is_queued_as_a_nash_average_job(guarded_client, league):
    response = guarded_client.post("/nash-evaluations", json=nash(league), headers=AUTH)
    assert response.status_code == 202
    job_id = response.json()["job_id"]
    queued = guarded_client.get("/jobs", params={"state": "queued", "kind": NASH_AVERAGE_JOB}).json()["items"]
    assert [(j["id"], j["run_id"], j["payload"]) for j in queued] == [
        (job_id, league.run_id, {"population_id": league.stage2})
    ]


@pytest.mark.parametrize(
    ("path", "change", "status", "named"),
    [
        ("/matchups", {"a": 777}, 404, "777"),
        ("/matchups", {"b": 778}, 404, "778"),
        ("/matchups", {"b": "hl-2"}, 422, "b"),
        ("/matchups", {"a": True}, 422, "a"),  # a JSON integer only: not true, "1" or 1.0
        ("/matchups", {"a": "1"}, 422, "a"),
        ("/matchups", {"episodes": 4.0}, 422, "episodes"),
        ("/nash-evaluations", {"population_id": True}, 422, "population_id"),
        ("/matchups", {"episodes": 0}, 422, "episodes"),
        ("/matchups", {"seed": -1}, 422, "seed"),
        ("/matchups", {"surprise": 1}, 422, "surprise"),
        ("/nash-evaluations", {"population_id": 779}, 404, "779"),
        ("/nash-evaluations", {"population_id": 0}, 422, "population_id"),
        ("/nash-evaluations", {"policy_ids": [3, 4]}, 422, "policy_ids"),
    ],
)
def test_bad_requests_name_what_is_wrong_and_queue_nothing(guarded_client, engine, league, path, change, status, named):
    body = {**(matchup(league) if path == "/matchups" else nash(league)), **change}
    response = guarded_client.post(path, json=body, headers=AUTH)
    assert response.status_code == status
    assert named in response.json()["message"]
    assert job_count(engine) == SEEDED_JOBS


def test_a_matchup_is_within_one_run(guarded_client, engine, league):
    with write_session(engine) as session:
        stranger = register_policy(session, create_run(session, "another").id, "x-0", "flat").id
    body = {**matchup(league), "b": stranger}
    response = guarded_client.post("/matchups", json=body, headers=AUTH)
    assert response.status_code == 422 and "within one run" in response.json()["message"]
    same = guarded_client.post("/matchups", json={**matchup(league), "b": league.hl[0]}, headers=AUTH)
    assert same.status_code == 422 and "two different policies" in same.json()["message"]
    assert job_count(engine) == SEEDED_JOBS
