"""The routes that queue work: disabled with no token configured, refused with a wrong or missing
token, and otherwise a 202 with the id of a job in league's queue."""

from __future__ import annotations

import pytest

from league.db import read_session
from league.models import Job
from league.requests import MATCHUP_JOB, NASH_EVALUATION_JOB, REQUEST_PRIORITY
from tests.api.conftest import TOKEN

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def matchup(league) -> dict:
    return {"side_a": {"policy_id": league.hl[0]}, "side_b": {"population_id": league.stage2}, "episodes": 64}


def nash(league) -> dict:
    return {"policy_ids": list(league.hl), "population_ids": [league.stage2, league.fsp], "episodes_per_pair": 32}


@pytest.mark.parametrize("path", ["/matchups", "/nash-evaluations"])
def test_without_a_configured_token_the_write_routes_are_disabled(client, league, path):
    body = matchup(league) if path == "/matchups" else nash(league)
    for headers in ({}, AUTH, {"Authorization": "Bearer "}):
        response = client.post(path, json=body, headers=headers)
        assert response.status_code == 503
        assert "HCSP_API_TOKEN" in response.json()["detail"]


@pytest.mark.parametrize(
    "headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}, {"Authorization": TOKEN}]
)
def test_a_missing_or_wrong_token_is_401(guarded_client, engine, league, headers):
    response = guarded_client.post("/matchups", json=matchup(league), headers=headers)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    with read_session(engine) as session:
        assert session.query(Job).count() == 2  # only the seeded jobs


def test_a_matchup_request_is_queued_as_a_job(guarded_client, engine, league):
    response = guarded_client.post("/matchups", json=matchup(league), headers=AUTH)
    assert response.status_code == 202
    accepted = response.json()
    assert (accepted["kind"], accepted["state"], accepted["url"]) == (
        MATCHUP_JOB,
        "queued",
        f"/jobs/{accepted['job_id']}",
    )
    with read_session(engine) as session:
        job = session.get(Job, accepted["job_id"])
        assert job.priority == REQUEST_PRIORITY
        assert job.payload == {
            "side_a": {"policy_id": league.hl[0], "population_id": None},
            "side_b": {"policy_id": None, "population_id": league.stage2},
            "episodes": 64,
        }
    assert response.headers["location"] == accepted["url"]
    assert guarded_client.get(accepted["url"]).json()["state"] == "queued"


def test_a_nash_evaluation_request_is_queued_as_a_job(guarded_client, engine, league):
    response = guarded_client.post("/nash-evaluations", json=nash(league), headers=AUTH)
    assert response.status_code == 202
    job_id = response.json()["job_id"]
    queued = guarded_client.get("/jobs", params={"state": "queued", "kind": NASH_EVALUATION_JOB}).json()["items"]
    assert [j["id"] for j in queued] == [job_id]
    assert queued[0]["payload"] == {
        "policy_ids": list(league.hl),
        "population_ids": [league.stage2, league.fsp],
        "episodes_per_pair": 32,
        "solver": "maxent_nash",
    }


@pytest.mark.parametrize(
    ("path", "change", "status", "named"),
    [
        ("/matchups", {"side_a": {"policy_id": 777}}, 404, "777"),
        ("/matchups", {"side_b": {"population_id": 778}}, 404, "778"),
        ("/matchups", {"side_a": {"policy_id": 3, "population_id": 1}}, 422, "side_a"),
        ("/matchups", {"episodes": 0}, 422, "episodes"),
        ("/matchups", {"surprise": 1}, 422, "surprise"),
        ("/nash-evaluations", {"policy_ids": [3]}, 422, "policy_ids"),
        ("/nash-evaluations", {"policy_ids": [3, 3]}, 422, "policy_ids"),
        ("/nash-evaluations", {"solver": "alpharank"}, 422, "solver"),
        ("/nash-evaluations", {"population_ids": [779]}, 404, "779"),
        ("/nash-evaluations", {"run_id": 780}, 404, "780"),
    ],
)
def test_bad_requests_name_what_is_wrong_and_queue_nothing(guarded_client, engine, league, path, change, status, named):
    body = {**(matchup(league) if path == "/matchups" else nash(league)), **change}
    response = guarded_client.post(path, json=body, headers=AUTH)
    assert response.status_code == status
    assert named in response.json()["message"]
    with read_session(engine) as session:
        assert session.query(Job).count() == 2
