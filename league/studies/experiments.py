"""Evaluation experiments kept in the league database: `hcsp eval experiment PRESET` and
`hcsp eval nash-averaging --policies ...`.

An experiment is one TOML preset (presets/experiments/) of one of three kinds:

- ``head_to_head``: the ``subject`` side against each of the ``opponents``, ``episodes`` x
  ``seeds`` per matchup, with the head-to-head protocol of `league.running.matchup`. A side is a
  population.json (its members drawn per episode by their weights; ``FILE#NAME``: that member
  alone), a flat or high-level checkpoint, a Stage III refinement's checkpoint folder (the
  candidate it saved), or a built-in (``bot``, ``paper_bot``, ``random``).
- ``nash_averaging``: every pair of the ``policies`` played, then the maximum-entropy Nash mixture
  of the payoff and each group's win rate against it (`league.evaluation.nash_averaging`). A policy is one
  network: a checkpoint, ``bot`` or ``random``, or a member of a population.json:
  ``FILE#NAME`` names it, a bare ``FILE`` is its member of the largest weight.
- ``over_runs``: the same comparison made by independent runs, each a head-to-head experiment in
  the database (``of``), taken together: each one's matchup against the ``opponent`` label and the
  win rates' mean and spread over the runs, as the paper reports a figure over seeds. It plays
  nothing; each experiment it names must be finished first.

The experiment is a run in the database named by the preset's ``name``: each side is registered
(a population of its members, with the file's weights as its meta-strategy), every matchup seed
is a job whose result holds its rally figures, and every result is recorded once under the job's
id and seed. Run again, it skips what was recorded, so a killed experiment resumes where it
stopped; run with another configuration under the same name, it refuses.

An experiment that names others in ``reuse`` takes their recorded result for a matchup seed they
played the same way rather than playing it again: the same two sides in the same order by content
(`fingerprint`: every file a side loads, by its sha256, and the shipped skills), the same episodes,
seed and games. The result is copied under this experiment's own job and sides and says where it
came from; the code that played it is not compared, so reuse within one database and one version.

The configuration is `league.studies.experiment_config`, the sides `league.studies.entrants`,
and what a finished experiment recorded is read back by `league.studies.experiment_summary`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import sqlalchemy as sa

from league.running.matchup import (
    play_matchup,
)
from league.store import jobs, registry
from league.store.db import read_session, with_retry, write_session
from league.store.models import Job, Population, Run, utcnow
from league.store.results import Side, record_result
from league.studies.entrants import Entrant, entrant
from league.studies.experiment_config import JOB_KIND, WORKER, ExperimentConfig, Label
from league.studies.experiment_summary import independent_runs, summary
from sim.errors import UserError


# ------------------------------------------------------------------------------ the database
@dataclass
class Registered:
    run_id: int
    populations: dict[Label, int]  # each entrant's population
    policies: dict[Label, list[int]]  # its members' policy ids
    weights: dict[Label, list[float]]


def register(engine: sa.Engine, config: ExperimentConfig, entrants: list[Entrant]) -> Registered:
    """The experiment's run, its entrants' policies and populations: created once, found again
    when the experiment resumes (with the same configuration only)."""
    def attempt() -> Registered:
        with write_session(engine) as s:
            run = _stored_run(s, config) or registry.create_run(s, config.name,
                                                                 {"experiment": config.model_dump(mode="json")})
            if "fingerprints" not in run.config:  # what each side played, for experiments that reuse its games
                run.config = {**run.config, "fingerprints": {e.label: e.fingerprint for e in entrants}}
            registry.set_run_status(s, run.id, "running")
            found = {p.name: p for p in s.scalars(sa.select(Population).where(Population.run_id == run.id))}
            out = Registered(run.id, {}, {}, {})
            for e in entrants:
                population = found.get(e.label)
                if population is None:
                    population = registry.create_population(s, run.id, e.label, e.solver)
                    for row in e.members:
                        policy = registry.register_policy(s, run.id, **row)
                        registry.add_member(s, population.id, policy.id)
                    registry.record_meta_strategy(s, population.id, 0, e.solver, e.contender.weights)
                out.populations[e.label] = population.id
                out.policies[e.label] = registry.member_ids(s, population.id)
                out.weights[e.label] = list(e.contender.weights)
            return out

    return with_retry(attempt)


# keys that change the report, not what is played
PRESENTATION = ("paper", "notes", "runs", "table", "tables", "conclusions", "average_of", "shown")
# ... and those that change where a result comes from, not what it is
NOT_PLAYED = (*PRESENTATION, "reuse")


def _played(config: dict[str, Any]) -> dict[str, Any]:
    """What decides the games. A key left empty (None, {} or []) is the same as one absent, so an
    experiment stored before a key existed resumes. An over_runs experiment plays none, so only its
    kind: another list of runs under its name simply replaces the stored one."""
    if config.get("kind") == "over_runs":
        return {"kind": "over_runs"}
    return {k: v for k, v in config.items() if k not in NOT_PLAYED and v not in (None, {}, [])}


def _presented(config: dict[str, Any]) -> dict[str, Any]:
    """What only the report shows (`PRESENTATION`), a key left empty the same as one absent."""
    return {k: v for k, v in config.items() if k in PRESENTATION and v not in (None, {}, [])}


def _stored_run(s: Any, config: ExperimentConfig) -> Run | None:
    """The experiment's run in the database (None when there is none yet), its stored
    configuration brought up to the preset's where only what the report shows differs; another
    configuration under the same name is refused."""
    stored = config.model_dump(mode="json")
    run = s.scalars(sa.select(Run).where(Run.name == config.name)).first()
    if run is None:
        return None
    if _played(run.config.get("experiment", {})) != _played(stored):
        raise UserError(f"the database already has a run named {config.name!r} with another configuration; "
                        "name the experiment differently or use another --db")
    if run.config["experiment"] != stored:
        run.config = {**run.config, "experiment": stored}
    return run


def refresh_presentation(engine: sa.Engine, config: ExperimentConfig) -> bool:
    """Brings a stored experiment's keys that change only the report (`PRESENTATION`: its paper
    figures, conclusions, notes, tables) up to the preset's, playing nothing; whether any changed.
    An experiment the database lacks is left alone; one stored with other games is refused."""
    def attempt() -> bool:
        with write_session(engine) as s:
            run = s.scalars(sa.select(Run).where(Run.name == config.name)).first()
            if run is None:
                return False
            before = _presented(run.config.get("experiment", {}))
            return _presented(_stored_run(s, config).config["experiment"]) != before

    return with_retry(attempt)


def _finished(engine: sa.Engine, config: ExperimentConfig) -> bool:
    """Whether the database holds this experiment with every matchup seed of it played (and its
    Nash evaluation solved); its stored presentation keys are brought up to the preset's."""
    from league.store.models import NashEvaluation

    def attempt() -> bool:
        with write_session(engine) as s:
            run = _stored_run(s, config)
            if run is None:
                return False
            done = s.scalar(sa.select(sa.func.count()).select_from(Job).where(
                Job.run_id == run.id, Job.kind == JOB_KIND, Job.state == "done"))
            if done < len(config.matchups()) * config.seeds:
                return False
            return config.kind != "nash_averaging" or s.scalar(
                sa.select(NashEvaluation.id).where(NashEvaluation.run_id == run.id)) is not None

    return with_retry(attempt)


def _job_for(engine: sa.Engine, run_id: int, payload: dict[str, Any]) -> Job | None:
    """The matchup seed's job, owned by this process; None when it is done. A job that an
    earlier, killed process left running is taken over and played again (its result, if it was
    recorded, is not counted twice: the key is the job's id and seed)."""

    def attempt() -> Job | None:
        with write_session(engine) as s:
            same = [j for j in s.scalars(sa.select(Job).where(Job.run_id == run_id, Job.kind == JOB_KIND))
                    if j.payload == payload]
            if same and same[0].state == "done":
                return None
            job = same[0] if same else jobs.enqueue(s, JOB_KIND, payload, run_id=run_id)
            job.state, job.worker, job.attempts = "running", WORKER, job.attempts + 1
            job.claimed_at = job.heartbeat_at = utcnow()
            s.flush()
            s.expunge(job)
            return job

    return with_retry(attempt)


# ---------------------------------------------------------------------------------- running
def run_experiment(config: ExperimentConfig, engine: sa.Engine,
                   on_result: Callable[[dict[str, Any]], None] = lambda _: None) -> dict[str, Any]:
    """Plays what the database lacks, then (Nash averaging) solves; returns `summary`. A finished
    experiment loads no side and plays nothing: only what changes the report is updated. An
    over_runs experiment checks that the experiments it names are finished, and records itself."""
    if config.kind == "over_runs":
        return _record_over_runs(engine, config)
    if _finished(engine, config):
        return summary(engine, config.name)
    entrants = {label: entrant(label, ref, config.kind) for label, ref in config.sides().items()}
    reg = register(engine, config, list(entrants.values()))
    per_policy = config.kind == "nash_averaging"

    def side(label: Label) -> Side:
        if per_policy:
            return Side(policy_id=reg.policies[label][0])
        return Side(population_id=reg.populations[label], weights=reg.weights[label])

    todo = [(a, b, config.seed + k) for a, b in config.matchups() for k in range(config.seeds)]
    played = _reusable(engine, config, reg.run_id)
    for n, (a, b, seed) in enumerate(todo, 1):
        payload = {"a": a, "b": b, "seed": seed, "episodes": config.episodes}
        job = _job_for(engine, reg.run_id, payload)
        if job is None:
            continue
        found = played.get((entrants[a].fingerprint, entrants[b].fingerprint, seed)) if played else None
        if found is not None:
            result = {**found, **payload}
            w, d, l = (result[k] for k in ("wins", "draws", "losses"))
        else:
            report = play_matchup(entrants[a].contender, entrants[b].contender, config.episodes, 1, seed,
                                  config.games, nthread=config.threads)
            row = report["seeds"][0]
            w, d, l = (row["a"][k] for k in ("wins", "draws", "losses"))
            result = {**payload, "wins": w, "draws": d, "losses": l, "win_rate": row["a"]["win_rate"],
                      "ci95": row["a"]["ci95"], "rally": row["rally"], "env_steps": row["env_steps"],
                      "wall_s": row["wall_s"], "fault_counts": report["fault_counts"]}
        record_result(engine, side(a), side(b), seed=seed, wins=w, draws=d, losses=l,
                      fault_counts=result["fault_counts"], job_id=job.id, run_id=reg.run_id)
        jobs.finish(engine, job.id, WORKER, result)
        on_result({**result, "done": n, "of": len(todo)})
    if per_policy:
        _nash_evaluation(engine, config, reg, entrants)
    with write_session(engine) as s:
        registry.set_run_status(s, reg.run_id, "done")
    return summary(engine, config.name)


def _record_over_runs(engine: sa.Engine, config: ExperimentConfig) -> dict[str, Any]:
    """An over_runs experiment's run, once every experiment it names is finished and holds a
    matchup against its opponent; refused, naming them, while one is not."""
    parts = independent_runs(engine, config)
    if problems := [f"{p['experiment']!r} {p['problem']}" for p in parts if "problem" in p]:
        raise UserError(f"{config.name}: {'; '.join(problems)}; run each first (`hcsp eval experiment`, or the "
                        "league run whose [finish] plays it)")
    reg = register(engine, config, [])  # it plays nothing (`_played`): a changed list replaces the stored one
    with write_session(engine) as s:
        registry.set_run_status(s, reg.run_id, "done")
    return summary(engine, config.name)


def _reusable(engine: sa.Engine, config: ExperimentConfig, run_id: int) -> dict[tuple[str, str, int], dict[str, Any]]:
    """The results this experiment may take from those its ``reuse`` names, by (the two sides'
    fingerprints, seed): matchup seeds they played themselves at the same episodes and games,
    each result with its figures of compute moved under ``reused_from`` (this experiment spent
    none on it). An experiment named there that the database lacks is refused."""
    if not config.reuse:
        return {}

    def attempt() -> dict[tuple[str, str, int], dict[str, Any]]:
        out: dict[tuple[str, str, int], dict[str, Any]] = {}
        with read_session(engine) as s:
            for name in config.reuse:
                source = s.scalars(sa.select(Run).where(Run.name == name)).first()
                if source is None or "experiment" not in source.config:
                    raise UserError(f"reuse names {name!r}, no experiment in this database; run it first or "
                                    "leave it out of reuse")
                if source.id == run_id:
                    continue
                theirs = source.config["experiment"]
                prints = source.config.get("fingerprints", {})
                if (theirs.get("episodes"), theirs.get("games")) != (config.episodes, config.games):
                    continue
                for job in s.scalars(sa.select(Job).where(Job.run_id == source.id, Job.kind == JOB_KIND,
                                                          Job.state == "done").order_by(Job.id)):
                    a, b = job.payload["a"], job.payload["b"]
                    if a not in prints or b not in prints:
                        continue  # a side registered before fingerprints were kept
                    result = dict(job.result or {})
                    # where the games were played: this source, or the one it took them from
                    result.setdefault("reused_from", {"experiment": name, "job_id": job.id, "a": a, "b": b,
                                                      "env_steps": result.get("env_steps", 0),
                                                      "wall_s": result.get("wall_s", 0.0)})
                    out.setdefault((prints[a], prints[b], int(job.payload["seed"])),
                                   {**result, "env_steps": 0, "wall_s": 0.0})
        return out

    return with_retry(attempt)


def _nash_evaluation(engine: sa.Engine, config: ExperimentConfig, reg: Registered,
                     entrants: dict[Label, Entrant]) -> None:
    from league.evaluation.nash_averaging import evaluate
    from league.store.models import NashEvaluation

    with read_session(engine) as s:
        if s.scalar(sa.select(NashEvaluation.id).where(NashEvaluation.run_id == reg.run_id)) is not None:
            return
    groups = dict(config.groups)
    if not groups:
        for label in config.policies:
            groups.setdefault(entrants[label].group, []).append(label)
    groups.update({label: [label] for label in config.scored})

    def attempt() -> list[int]:
        with write_session(engine) as s:
            found = {p.name: p.id for p in s.scalars(sa.select(Population).where(Population.run_id == reg.run_id))}
            ids = []
            for group, labels in groups.items():
                name = f"group:{group}"
                if name not in found:
                    population = registry.create_population(s, reg.run_id, name, "fsp")
                    for label in labels:
                        registry.add_member(s, population.id, reg.policies[label][0])
                    found[name] = population.id
                ids.append(found[name])
            return ids

    group_ids = with_retry(attempt)
    evaluate(engine, [reg.policies[label][0] for label in config.policies], group_ids, run_id=reg.run_id)


