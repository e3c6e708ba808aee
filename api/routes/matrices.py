"""The win-rate matrix of a population or of an explicit policy list, as JSON and as a PNG heatmap."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response

from api.deps import MatricesDep
from api.params import IdPath
from api.schemas import ID_MAX, MAX_MATRIX_POLICIES, MatrixOut

router = APIRouter(tags=["matrix"])

PNG = {200: {"content": {"image/png": {}}, "description": "the win-rate heatmap"}}
PolicyIds = Annotated[
    list[Annotated[int, Query(ge=1, le=ID_MAX)]],
    Query(min_length=1, max_length=MAX_MATRIX_POLICIES, description="repeat the parameter: ?policy_ids=3&policy_ids=7"),
]


def _distinct(policy_ids: list[int]) -> list[int]:
    if len(set(policy_ids)) != len(policy_ids):
        raise RequestValidationError(
            [{"loc": ("query", "policy_ids"), "msg": f"policy ids repeat in {policy_ids}", "type": "value_error"}]
        )
    return policy_ids


@router.get("/populations/{population_id}/matrix", response_model=MatrixOut)
def population_matrix(matrices: MatricesDep, population_id: IdPath) -> Response:
    """The matrix over the population's members, in member order."""
    return Response(matrices.population(population_id, "json"), media_type="application/json")


@router.get("/populations/{population_id}/matrix.png", response_class=Response, responses=PNG)
def population_heatmap(matrices: MatricesDep, population_id: IdPath) -> Response:
    return Response(matrices.population(population_id, "png"), media_type="image/png")


@router.get("/matrix", response_model=MatrixOut)
def policies_matrix(matrices: MatricesDep, policy_ids: PolicyIds) -> Response:
    """The matrix over the given policies, in the order given."""
    return Response(matrices.policies(_distinct(policy_ids), "json"), media_type="application/json")


@router.get("/matrix.png", response_class=Response, responses=PNG)
def policies_heatmap(matrices: MatricesDep, policy_ids: PolicyIds) -> Response:
    return Response(matrices.policies(_distinct(policy_ids), "png"), media_type="image/png")
