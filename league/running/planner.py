"""The planner: from the database's state alone, the run's next stage and its jobs. Pure.

The Coordinator reads a `Snapshot` in one transaction, asks `plan`, and applies the `Decision`
(enqueues its jobs, records its meta-strategy, sets the run's status) in the same transaction;
it never decides a stage itself. Stages, in order, each taken when the earlier ones have nothing
left to do:

1. failed: a job failed for good; the run stops, naming it.
2. evaluate: matrix cells with fewer than ``episodes x seeds`` episodes get matchup jobs,
   least-played first, from the evaluation's own episode budget (failed when it is spent).
3. solved: the members changed since the last meta-strategy; solve the meta-game (the caller
   records it and plans again).
4. seed / train: the population is short of its size. A high-level population starts from a
   uniformly random legal high level (`seed_random`, registered without training); every later
   member is a best response trained against the current meta-strategy (`train_flat` or
   `train_high_level`, by the population's kind).
5. nash_average: once, when the population is full (if configured).
6. refine (Stage III, when ``stage3.skills`` names any): the next group of skills without a
   finished `refine_skill` job, one job at a time, in the configured order.
7. stage3_train: when a refinement kept a skill (the pool grew), a high level over the grown
   pool, trained against the Stage II population (`train_high_level` with stage 3), once. With
   ``stage3.adopt_when_ungrown`` and no kept skill that grows the pool (only Serve or Receive
   kept), or ``stage3.adopt_when_grown`` and one that does, stage3_adopt instead: the last kept
   candidate joins the Stage III population (`adopt_candidate`, no training).
8. done (also when no refinement passed its threshold: the pool did not grow).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from league.evaluation.matrix import MatchCounts
from league.meta.solvers import solve
from league.running.config import LeagueConfig
from sim.options import REFINABLE

TRAIN_KIND = {"flat": "train_flat", "high_level": "train_high_level"}


@dataclass(frozen=True)
class Snapshot:
    """What the planner reads: the run's failed jobs, its population and what was played."""

    failed: list[tuple[int, str, str]]  # (job id, kind, error) of jobs failed for good
    members: list[int]  # the population's policy ids, in joining order
    counts: MatchCounts  # the members' matrix
    spent_episodes: int  # matchup episodes the run has recorded
    strategy_ids: list[int] | None  # the members the latest meta-strategy covers (None: none yet)
    nash_done: bool  # the run has a Nash-averaging evaluation
    population_id: int
    refined: list[tuple[list[str], dict[str, Any]]] = field(default_factory=list)  # finished refine_skill jobs
    stage3_members: list[int] = field(default_factory=list)  # the Stage III population's policy ids


@dataclass(frozen=True)
class JobSpec:
    kind: str
    payload: dict[str, Any]
    priority: int = 0


@dataclass(frozen=True)
class Decision:
    stage: str
    jobs: list[JobSpec] = field(default_factory=list)
    strategy: list[float] | None = None  # a meta-strategy over the members to record
    status: str | None = None  # the run's new status ("failed", "done")
    error: str | None = None


def plan(config: LeagueConfig, snap: Snapshot) -> Decision:
    c = config
    if snap.failed:
        error = "; ".join(f"job {i} ({kind}) failed for good: {e}" for i, kind, e in snap.failed)
        return Decision("failed", status="failed", error=error)
    members, counts = snap.members, snap.counts
    target = c.evaluation.episodes * c.evaluation.seeds
    short = [(int(counts.episodes[i, j]), members[i], members[j])
             for i in range(len(members)) for j in range(i + 1, len(members)) if counts.episodes[i, j] < target]
    if short:
        spent, queued = snap.spent_episodes, []
        for played, a, b in sorted(short):  # the least-played cells first
            for k in range(played // c.evaluation.episodes, c.evaluation.seeds):
                if spent + c.evaluation.episodes > c.evaluation.budget_episodes:
                    break
                spent += c.evaluation.episodes
                queued.append(JobSpec("matchup", {"a": a, "b": b, "episodes": c.evaluation.episodes,
                                                  "seed": c.run.seed + k}, priority=-played))
        if queued:
            return Decision("evaluate", queued)
        return Decision("failed", status="failed",
                        error=(f"evaluation.budget_episodes {c.evaluation.budget_episodes} is spent ({spent} "
                               f"episodes played) with {len(short)} matrix cells short of {target} episodes"))
    if members and snap.strategy_ids != members:
        weights = solve(c.population.solver, counts.payoff()) if len(members) > 1 else [1.0]
        return Decision("solved", strategy=[float(w) for w in weights])
    if len(members) < c.population.size:
        if c.population.kind == "high_level" and not members:
            return Decision("seed", [JobSpec("seed_random", {"generation": 0})])
        return Decision("train", [JobSpec(TRAIN_KIND[c.population.kind], {"generation": len(members)})])
    if c.evaluation.nash_average and not snap.nash_done:
        return Decision("nash_average", [JobSpec("nash_average", {"population_id": snap.population_id})])
    if c.stage3.skills:
        finished = [list(skills) for skills, _ in snap.refined]
        for group in c.stage3.groups():
            if group not in finished:
                return Decision("refine", [JobSpec("refine_skill", {"skills": group})])
        kept = [result for _, result in snap.refined if result.get("kept")]
        if kept and not snap.stage3_members:
            grew = any(skill in REFINABLE for result in kept for skill in result.get("skills", []))
            if c.stage3.adopt_when_grown if grew else c.stage3.adopt_when_ungrown:
                return Decision("stage3_adopt", [JobSpec("adopt_candidate", {"stage": 3})])
            return Decision("stage3_train", [JobSpec("train_high_level", {"generation": 0, "stage": 3})])
    return Decision("done", status="done")
