"""Property-based fuzzing over the OpenAPI document (schemathesis against the ASGI app): whatever
a client sends to any operation, no answer is a 5xx, and every documented answer matches its
schema. Hypothesis drives schemathesis' strategies directly (its pytest plugin's fixture loader
does not run under this pytest)."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error, response_schema_conformance

from api.app import create_app
from league.store.db import open_database
from tests.api.conftest import TOKEN
from tests.api.seed import seed_league

EXAMPLES_PER_OPERATION = 30


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory):
    engine = open_database(f"sqlite:///{tmp_path_factory.mktemp('fuzz') / 'league.db'}")
    seed_league(engine)
    yield schemathesis.openapi.from_asgi("/openapi.json", create_app(engine, token=TOKEN))
    engine.dispose()


def test_the_fuzzer_sees_every_operation(api_schema):
    labels = {result.ok().label for result in api_schema.get_all_operations()}
    assert {"GET /populations/{population_id}/matrix", "POST /matchups", "POST /nash-evaluations",
            "GET /replays/{replay_id}/frames", "GET /reports/latest", "GET /matchup"} <= labels
    assert len(labels) == 30


@pytest.mark.parametrize("mode", list(schemathesis.GenerationMode), ids=lambda mode: mode.value)
def test_no_input_makes_the_api_fail(api_schema, mode):
    """Positive mode sends what the schema allows; negative mode sends what it forbids."""
    for result in api_schema.get_all_operations():
        operation = result.ok()
        takes_input = any(len(part) for part in (operation.path_parameters, operation.query, operation.body))
        if mode is schemathesis.GenerationMode.NEGATIVE and not takes_input:
            continue  # nothing to send that the schema forbids

        @given(case=operation.as_strategy(generation_mode=mode))
        @settings(
            max_examples=EXAMPLES_PER_OPERATION,
            deadline=None,
            database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
        )
        def no_server_error(case) -> None:
            case.call_and_validate(
                headers={"Authorization": f"Bearer {TOKEN}"}, checks=[not_a_server_error, response_schema_conformance]
            )

        no_server_error()
