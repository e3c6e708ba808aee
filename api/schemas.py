"""The API's response and request bodies (pydantic v2): what a client can rely on."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Generic, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from league.store.locations import shown, shown_json
from league.store.models import JOB_STATES, LEAGUE_ROLES, POLICY_KINDS, RUN_STATES

ID_MAX = 2**31 - 1  # ids are 32-bit integers on PostgreSQL
MAX_MATRIX_POLICIES = 200

PolicyKind = Literal[POLICY_KINDS]  # type: ignore[valid-type]
JobState = Literal[JOB_STATES]  # type: ignore[valid-type]
RunStatus = Literal[RUN_STATES]  # type: ignore[valid-type]
LeagueRole = Literal[LEAGUE_ROLES]  # type: ignore[valid-type]
# A request body's id and counts are JSON integers: true, 1.0 or "1" is refused (422), not read as 1
IdInt = Annotated[int, Field(ge=1, le=ID_MAX, strict=True)]


def as_utc(moment: datetime) -> datetime:
    """A moment the league wrote in UTC, with its offset (SQLite hands it back without)."""
    return moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment


# The league writes UTC; SQLite hands it back without the offset, which RFC 3339 requires.
Timestamp = Annotated[datetime, AfterValidator(as_utc)]


# Locations in answers: relative to the repository as stored, an absolute one as its last part only
Location = Annotated[str, AfterValidator(shown)]
Record = Annotated[dict[str, Any], AfterValidator(shown_json)]


class Row(BaseModel):
    model_config = ConfigDict(from_attributes=True)


T = TypeVar("T")


class Page(BaseModel, Generic[T]):
    """One page of a list, newest first. Pass ``next_cursor`` as ``cursor`` for the next page;
    it is null on the last page."""

    items: list[T]
    limit: int
    next_cursor: int | None


class RunOut(Row):
    id: int
    name: str
    status: RunStatus
    config: Record
    created_at: Timestamp
    finished_at: Timestamp | None
    # the newest sign of life of its jobs (a heartbeat, a claim, a job made), and a running run
    # that has given none for its `[jobs] stale_s`: its process is dead, whatever its status says
    last_heartbeat_at: Timestamp | None = None
    stale: bool = False


class PolicyRef(Row):
    id: int
    name: str


class PolicyOut(Row):
    id: int
    run_id: int
    name: str
    kind: PolicyKind
    skill: str | None
    role: str | None
    league_role: LeagueRole | None = Field(description="main, main_exploiter, league_exploiter, or exploiter (of "
                                                       "one fixed target, in an exploitability evaluation)")
    stage: int | None
    parent_id: int | None
    checkpoint_path: Location | None
    checkpoint_sha256: str | None
    created_at: Timestamp
    meta: Record


class PolicyDetail(PolicyOut):
    lineage: list[PolicyRef] = Field(description="the policy's ancestors, parent first, oldest last")


class MemberOut(BaseModel):
    position: int
    policy_id: int
    policy_name: str
    weight: float | None = Field(description="weight in the current meta-strategy; null if it came later")


class CurrentStrategy(BaseModel):
    iteration: int
    solver: str
    created_at: Timestamp


class PopulationOut(BaseModel):
    id: int
    run_id: int
    name: str
    solver: str
    created_at: Timestamp
    members: list[MemberOut]
    meta_strategy: CurrentStrategy | None


class MetaStrategyOut(Row):
    id: int
    population_id: int
    iteration: int
    solver: str
    policy_ids: list[int]
    weights: list[float]
    created_at: Timestamp


class PoolEntryOut(Row):
    role: str
    option: int
    skill: str
    policy_id: int | None


class SkillPoolVersionOut(Row):
    id: int
    run_id: int
    version: int
    created_at: Timestamp
    entries: list[PoolEntryOut]


class JobOut(Row):
    id: int
    run_id: int | None
    kind: str
    state: JobState
    priority: int
    progress: float
    steps: int | None = None  # environment steps so far, where its kind tells them
    steps_per_s: float | None = None
    eta_s: float | None = None  # the seconds it expects still to need
    attempts: int
    max_attempts: int
    worker: str | None
    payload: Record
    result: Record | None
    error: Location | None
    created_at: Timestamp
    claimed_at: Timestamp | None
    heartbeat_at: Timestamp | None
    finished_at: Timestamp | None
    heartbeat_age_s: float | None = None  # seconds since its last sign of life, while it runs
    stale: bool = False  # running, and silent for longer than its run's `[jobs] stale_s`: dead


class SideOut(BaseModel):
    policy_id: int | None
    population_id: int | None
    name: str
    weights: list[float] | None


PointEnds = Annotated[dict[str, dict[str, int]], Field(
    description="how points ended: reason -> {a: points side A lost so, b: side B's, draw: drawn so}")]


class MatchupOut(BaseModel):
    """Every recorded result between two policies, both seatings and all seeds merged, from policy
    A's point of view: W/D/L, both win-rate conventions with 95% Wilson intervals, and how the
    points ended."""

    a: SideOut
    b: SideOut
    results: int
    episodes: int
    wins: int
    draws: int
    losses: int
    win_rate: float | None = Field(description="(W + D/2) / (W + D + L): draws as half")
    ci95: list[float]
    decisive_rate: float = Field(description="W / (W + L), 0.5 with no decisive point: the paper's convention")
    decisive_ci95: list[float]
    point_ends: PointEnds


class MatchResultOut(BaseModel):
    id: int
    run_id: int | None
    job_id: int | None
    side_a: SideOut
    side_b: SideOut
    seed: int
    episodes: int
    wins: int
    draws: int
    losses: int
    fault_counts: dict[str, int]
    win_rate: float | None = Field(description="side A's (W + D/2) / (W + D + L): draws as half")
    ci95: list[float] = Field(description="its 95% Wilson interval")
    decisive_rate: float = Field(description="side A's W / (W + L), 0.5 with no decisive point: the paper's")
    decisive_ci95: list[float] = Field(description="its 95% Wilson interval")
    point_ends: PointEnds
    created_at: Timestamp


class NashEvaluationOut(Row):
    id: int
    run_id: int | None
    job_id: int | None
    solver: str
    policy_ids: list[int]
    payoff: list[list[float]]
    weights: list[float]
    results: dict[str, Any] = Field(description="population id -> its result against the equilibrium mixture")
    created_at: Timestamp


class ExploitabilityEvaluationOut(Row):
    """Exploiters trained against one fixed target (``hcsp eval exploitability``) and each one's
    result against it. ``results``: the target, the configuration, per exploiter kind its budget in
    environment steps, each seed's head-to-head (wins, draws, losses, the win rate with draws as
    half and the decisive rate W / (W + L), each with its 95% interval, the rally figures and the
    learning curve) and the mean and spread over seeds; the target's mirror match; ``complete``."""

    id: int
    run_id: int
    target: str
    config: Record
    results: Record
    created_at: Timestamp
    finished_at: Timestamp | None


class MatrixOut(BaseModel):
    """The win-rate matrix over ``policy_ids`` (row policy's view, both seatings merged, draws
    as half a win), the counts behind it, a 95% Wilson interval per cell, the decisive rate
    W / (W + L) with its interval, and the payoff 2w - 1,
    rates rounded to 6 decimals. Unplayed cells have null win rate and payoff and the interval
    [0, 1]."""

    policy_ids: list[int]
    policy_names: list[str]
    last_result_id: int = Field(description="the newest match result when this matrix was derived (0: none)")
    win_rates: list[list[float | None]]
    payoff: list[list[float | None]]
    wins: list[list[int]]
    draws: list[list[int]]
    losses: list[list[int]]
    episodes: list[list[int]]
    ci_low: list[list[float]]
    ci_high: list[list[float]]
    decisive_rates: list[list[float | None]] = Field(
        description="W / (W + L) per cell (0.5 where every episode was a draw): the paper's convention")
    decisive_ci_low: list[list[float]]
    decisive_ci_high: list[list[float]]
    unplayed: list[Annotated[list[int], Field(min_length=2, max_length=2)]] = Field(
        description="policy-id pairs [a, b] that have no recorded episode"
    )


class ReplayOut(BaseModel):
    id: int
    run_id: int | None
    job_id: int | None
    name: str = Field(description="the MCAP file's name")
    sha256: str
    size_bytes: int
    episodes: int
    duration_s: float
    meta: dict[str, Any]
    created_at: Timestamp
    download_url: str


class ReplayFrames(BaseModel):
    """A replay decoded for drawing: each frame's position per control step, and its events."""

    id: int
    frames: list[str] = Field(description="frame names (drone0 ... drone5 and ball), in the order of `positions`")
    teams: list[int] = Field(description="each drone's team (0 plays at x > 0)")
    times_s: list[float]
    positions: list[list[list[float]]] = Field(description="(steps, frames, 3) in metres, every `every`-th step")
    events: list[dict[str, Any]] = Field(description="hits, net crossings and the point's end, by time")
    court: dict[str, float] = Field(description="half_length, half_width and net_height in metres")
    every: int


class ReportOut(BaseModel):
    """The newest results report (`hcsp report`): the runs it read and its headline table."""

    id: int
    runs: list[str]
    path: Location
    headline: list[dict[str, str]] = Field(
        description="rows of what, ours (draws as half), decisive and the paper's figure")
    created_at: Timestamp


class Health(BaseModel):
    status: Literal["ok"]
    schema_version: str | None
    schema_head: str


class MatchupRequest(BaseModel):
    """Games of policy ``a`` against policy ``b`` (of one run), played from both seatings."""

    model_config = ConfigDict(extra="forbid")

    a: IdInt
    b: IdInt
    episodes: int = Field(ge=1, le=100_000, strict=True)
    seed: int = Field(default=0, ge=0, le=ID_MAX, strict=True)


class NashEvaluationRequest(BaseModel):
    """A Nash averaging of the population's members (the max-entropy Nash mixture) and the
    population's result against that mixture."""

    model_config = ConfigDict(extra="forbid")

    population_id: IdInt


class JobAccepted(BaseModel):
    job_id: int
    kind: str
    state: JobState
    url: str = Field(description="where the job's state and progress can be read")
