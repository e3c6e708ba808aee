"""Health, Prometheus metrics, the dashboard's fixed files, and the OpenAPI document."""

from __future__ import annotations

import re

import pytest
from prometheus_client.parser import text_string_to_metric_families

from api.app import create_app
from league.store.db import head_version, make_engine
from tests.api.conftest import TestClient


def test_health_names_the_schema_version(client):
    body = client.get("/health").json()
    assert body["status"] == "ok"
    assert body["schema_version"] == body["schema_head"] == head_version()


def test_health_keeps_a_successful_check_half_a_second_and_then_asks_again(client, monkeypatch):
    from api.health import DatabaseCheck

    asked = []
    original = DatabaseCheck.check
    monkeypatch.setattr(DatabaseCheck, "check", lambda self: asked.append(1) or original(self))
    monkeypatch.setattr("api.health.CHECK_FRESH_S", 600.0)  # however slow this machine is
    for _ in range(3):
        assert client.get("/health").json()["status"] == "ok"
    assert len(asked) == 1  # one check stands for the requests after it
    monkeypatch.setattr("api.health.CHECK_FRESH_S", 0.0)
    client.get("/health")
    client.get("/health")
    assert len(asked) == 3


def test_health_is_503_when_the_database_cannot_be_reached(tmp_path):
    unreachable = make_engine(f"sqlite:///{tmp_path / 'no-such-dir' / 'league.db'}")
    with TestClient(create_app(unreachable, token="")) as client:
        response = client.get("/health")
        assert response.status_code == 503 and response.json()["status"] == "unavailable"
        listing = client.get("/runs")
        assert listing.status_code == 503 and "unavailable" in listing.json()["message"]
        for answer in (response, listing):  # where the database is stays with the operator
            assert "no-such-dir" not in answer.text and "sqlite" not in answer.text


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """(sample name, its labels sorted) -> value, as Prometheus' own parser reads the exposition."""
    return {
        (sample.name, tuple(sorted(sample.labels.items()))): sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
    }


def test_a_client_cannot_grow_the_metrics_by_inventing_methods(client, league):
    client.get("/metrics")
    before = client.get("/metrics").text
    for k in range(200):
        client.request(f"BREW{k}", "/runs")
    after = client.get("/metrics").text
    assert "BREW" not in after and 'method="other"' in after
    assert len(after.splitlines()) <= len(before.splitlines()) + 40  # one "other" series, not 200


def test_metrics_count_requests_by_route_template_and_gauge_the_league(client, league):
    for policy_id in league.hl:
        client.get(f"/policies/{policy_id}")
    client.get("/policies/999")
    client.get("/no/such/route")
    response = client.get("/metrics")
    assert response.headers["content-type"].startswith("text/plain; version=0.0.4")
    samples = _samples(response.text)
    route = (("method", "GET"), ("route", "/policies/{policy_id}"))

    def requests(*labels: tuple[str, str]) -> float:
        return samples[("hcsp_http_requests_total", tuple(sorted(labels)))]

    assert requests(*route, ("status", "200")) == 3
    assert requests(*route, ("status", "404")) == 1
    assert requests(("method", "GET"), ("route", "unmatched"), ("status", "404")) == 1
    assert samples[("hcsp_http_request_duration_seconds_count", route)] == 4
    assert samples[("hcsp_http_request_duration_seconds_bucket", tuple(sorted((*route, ("le", "+Inf")))))] == 4
    assert samples[("hcsp_policies", ())] == 5
    assert samples[("hcsp_match_results", ())] == 4
    assert samples[("hcsp_match_episodes", ())] == 40  # four results of 10 episodes
    assert (samples[("hcsp_jobs", (("state", "queued"),))], samples[("hcsp_jobs", (("state", "running"),))]) == (1, 1)


@pytest.mark.parametrize(
    ("path", "content_type", "contains"),
    [
        ("/", "text/html", "<title>hcsp league</title>"),
        ("/static/app.js", "text/javascript", "REFRESH_MS"),
        ("/static/pages.js", "text/javascript", "drawRoute"),
        ("/static/style.css", "text/css", "#heatmap"),
        ("/static/favicon.svg", "image/svg+xml", "<svg"),
        ("/favicon.ico", "image/svg+xml", "<svg"),  # a browser's own guess answers too: no 404 in its console
    ],
)
def test_dashboard_files_are_served(client, path, content_type, contains):
    response = client.get(path)
    assert response.status_code == 200 and response.headers["content-type"].startswith(content_type)
    assert contains in response.text


@pytest.mark.parametrize("path", ["/static/../app.py", "/static/%2e%2e/schemas.py", "/static/index.html", "/app.py"])
def test_no_route_serves_a_file_the_client_names(client, path):
    assert client.get(path).status_code == 404


def test_openapi_documents_every_route_and_the_bearer_scheme(client):
    schema = client.get("/openapi.json").json()
    for path in [
        "/health",
        "/metrics",
        "/runs",
        "/populations/{population_id}/matrix",
        "/matrix.png",
        "/jobs",
        "/nash-evaluations",
        "/matchups",
        "/policies/{policy_id}",
        "/results",
    ]:
        assert path in schema["paths"], path
    assert schema["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    assert schema["paths"]["/matchups"]["post"]["security"] == [{"HTTPBearer": []}]


@pytest.mark.parametrize(("page", "assets"), [("/docs", 3), ("/redoc", 2)])
def test_the_api_docs_load_only_this_servers_files(client, page, assets):
    html = client.get(page).text
    urls = re.findall(r'(?:src|href|url)\s*[=:]\s*["\']([^"\']+)["\']', html)
    assert len(urls) >= assets and all(url.startswith("/") and not url.startswith("//") for url in urls), urls
    for url in urls:
        assert client.get(url).status_code == 200, url


def test_each_app_counts_in_a_registry_of_its_own(engine, league):
    """prometheus-client's per-app registry, not the process-wide one: apps built side by side
    (as tests and benches do) neither collide on metric names nor count each other's requests."""
    from prometheus_client import REGISTRY

    with TestClient(create_app(engine, token="")) as first, TestClient(create_app(engine, token="")) as second:
        for _ in range(3):
            first.get("/runs")
        second.get("/runs")
        counts = []
        for client in (first, second):
            assert client.app.state.metrics.registry is not REGISTRY
            families = {f.name: f for f in text_string_to_metric_families(client.get("/metrics").text)}
            counts.append(
                sum(s.value for s in families["hcsp_http_requests"].samples if s.labels.get("route") == "/runs")
            )
        assert counts == [3, 1]
    assert not any(name.startswith("hcsp_") for name in REGISTRY._names_to_collectors)
