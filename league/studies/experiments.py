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
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import sqlalchemy as sa
from pydantic import ConfigDict, Field, ValidationError, ValidationInfo, model_validator

from league.evaluation.outcomes import over_seeds
from league.meta.solvers import SOLVERS
from league.running.config import RunName
from league.running.matchup import (
    BUILT_IN,
    Contender,
    candidate_side,
    candidate_training,
    checkpoint_side,
    is_candidate_folder,
    play_matchup,
)
from league.store import jobs, registry
from league.store.db import read_session, with_retry, write_session
from league.store.models import Job, Policy, Population, Run, utcnow
from league.store.results import Side, record_result
from sim.errors import UserError
from sim.tomlfiles import Seed, StrictModel, problems, read_toml
from workers.sides import BUILT_IN_HELP

KINDS = ("head_to_head", "nash_averaging", "over_runs")
JOB_KIND = "eval_matchup"
WORKER = "experiment"
Label = str


class Draw(StrictModel):
    """Policies of a Nash averaging drawn at random from trained populations, as the paper draws
    its ten: ``count`` members, without replacement and each equally likely, from every member of
    the population files ``from`` names (built-in members, the random high level, are never drawn),
    by ``seed``; with ``at_least``, that many are first drawn from each file and the rest from
    all the members left, so that every population is among them. A drawn member is the policy
    ``LABEL:MEMBER`` of the group ``LABEL``."""

    # a preset says ``from``; a stored configuration (its dump) says ``from_`` (merged with StrictModel's)
    model_config = ConfigDict(populate_by_name=True)

    count: int = Field(ge=2, le=100)
    seed: Seed = 0
    at_least: int = Field(0, ge=0)
    from_: dict[Label, str] = Field(alias="from", min_length=1)


class ExperimentConfig(StrictModel):
    """One experiment preset (the module's docstring). Labels name the sides in every table."""

    name: RunName
    kind: Literal["head_to_head", "nash_averaging", "over_runs"]
    episodes: int = Field(500, ge=4)  # per matchup and seed
    seeds: int = Field(3, ge=1)
    seed: Seed = 0  # the first seed
    games: int = Field(64, ge=1)  # games stepped together
    threads: int = Field(1, ge=1)  # MuJoCo threads
    subject: str | None = None  # head_to_head: the side played against each opponent
    subject_label: Label = "hcsp"
    opponents: dict[Label, str] = {}  # head_to_head: label -> side
    policies: dict[Label, str] = {}  # nash_averaging: label -> one policy
    # nash_averaging: a group's win rate against the mixture is its policies' mean (uniform);
    # without groups, each policy's population file is its group
    groups: dict[Label, list[Label]] = {}
    draw: Draw | None = None  # nash_averaging: policies drawn from trained populations (with `policies`, or alone)
    # nash_averaging: sides scored against the mixture without joining the set (each plays every
    # policy of it), each a group of its own: a bare population file is its member of the largest weight
    scored: dict[Label, str] = {}
    # nash_averaging: independent runs, by the groups or scored labels that stand for them: the
    # report shows their win rates against the mixture as a mean with its spread over the runs
    runs: dict[Label, list[Label]] = {}
    # over_runs: the head-to-head experiments of independent runs, and the opponent label whose
    # matchup each holds (the subject is each one's own)
    of: list[str] = []
    opponent: Label | None = None
    # the paper's figure beside ours in the report, by opponent or group label (and "average")
    paper: dict[Label, str] = {}
    # head_to_head: the opponents the report's average is over, as the paper averages them (empty:
    # every opponent); the average is shown when `paper` has an "average"
    average_of: list[Label] = []
    # the report's name for a side where it differs from its label: a label is part of what was
    # played, so a side renamed after its games (its files moved) keeps its label and shows this
    shown: dict[Label, str] = {}
    # sentences for the report's list of budgets against the paper's
    notes: list[str] = []
    # experiments in the same database whose matchup seeds played the same way are taken, not
    # played again (the module's docstring)
    reuse: list[str] = []
    # the report's summary table for this experiment's rows (`league.studies.report.TABLES`), and per
    # opponent, group or "average" where it differs
    table: Literal["headline", "beyond", "ablations", "other"] = "headline"
    tables: dict[Label, Literal["headline", "beyond", "ablations", "other"]] = {}
    # one sentence per row of the summary tables: what we conclude from it, by opponent, group,
    # independent runs' key or "average"
    conclusions: dict[Label, str] = {}

    @model_validator(mode="after")
    def _sides_for_the_kind(self, info: ValidationInfo) -> ExperimentConfig:
        if self.kind != "over_runs" and (self.of or self.opponent is not None):
            raise ValueError("of and opponent belong to an over_runs experiment")
        if self.kind == "over_runs":
            if len(set(self.of)) < 2 or len(set(self.of)) < len(self.of) or self.opponent is None:
                raise ValueError("an over_runs experiment needs `of`, at least 2 different experiments, and the "
                                 f"`opponent` label of their matchup; got of = {self.of}, opponent = {self.opponent}")
            played = ("subject", "opponents", "policies", "groups", "scored", "runs", "draw", "reuse")
            if given := [k for k in played if getattr(self, k) not in (None, {}, [])]:
                raise ValueError(f"an over_runs experiment takes {', '.join(given)} from the experiments it "
                                 "names (`of`); leave them out of it")
        elif self.kind == "head_to_head":
            if self.subject is None or not self.opponents:
                raise ValueError("a head_to_head experiment needs a subject and at least one opponent")
            if self.policies or self.groups or self.scored or self.runs:
                raise ValueError("policies, groups, scored and runs belong to a nash_averaging experiment")
            if self.subject_label in self.opponents:
                raise ValueError(f"subject_label {self.subject_label!r} is also an opponent's label")
            unknown = [x for x in self.average_of if x not in self.opponents]
            if unknown:
                raise ValueError(f"average_of names {', '.join(map(repr, unknown))}, no opponent; opponents are "
                                 f"{', '.join(self.opponents)}")
        else:
            # a stored configuration holds its drawn policies: drawn again, they would be twice
            if self.draw is not None and not (info.context or {}).get("stored"):
                self._drawn(self.draw)
            if len(self.policies) < 2:
                raise ValueError(f"a nash_averaging experiment needs at least 2 policies, got {len(self.policies)}")
            if self.subject is not None or self.opponents:
                raise ValueError("subject and opponents belong to a head_to_head experiment")
            for group, labels in self.groups.items():
                unknown = [x for x in labels if x not in self.policies]
                if unknown or not labels:
                    raise ValueError(f"group {group!r} names {unknown or 'no'} policies; policies are "
                                     f"{', '.join(self.policies)}")
            taken = [x for x in self.scored if x in self.policies or x in self.groups]
            if taken:
                raise ValueError(f"scored {', '.join(map(repr, taken))} is also a policy's or a group's label")
            known = [*self.groups, *self.scored]
            for name, labels in self.runs.items():
                unknown = [x for x in labels if x not in known]
                if unknown or len(labels) < 2:
                    raise ValueError(f"runs.{name} names {unknown or labels}; it needs at least 2 of the groups "
                                     f"(given or drawn) and scored sides, which are {', '.join(known) or 'none'}")
        labels = self.sides()
        unknown = [x for x in self.shown if x not in labels]
        if unknown:
            raise ValueError(f"shown names {', '.join(map(repr, unknown))}, no side; sides are {', '.join(labels)}")
        return self

    def _drawn(self, draw: Draw) -> None:
        """Adds the drawn members to ``policies`` and ``groups`` (the labels' order is the draw's);
        with no groups given, each policy named beside the draw is a group of its own."""
        from workers.population_file import read_population_file

        if not self.groups:
            self.groups = {label: [label] for label in self.policies}

        pool: list[tuple[Label, str]] = []
        for label, path in draw.from_.items():
            try:
                _, members = read_population_file(path)
            except UserError as exc:
                raise ValueError(f"draw.from.{label}: {exc}") from None
            trained = [(label, m["name"]) for m in members if "builtin" not in m]
            if len(trained) < draw.at_least:
                raise ValueError(f"draw.from.{label}: {len(trained)} trained members, fewer than draw.at_least "
                                 f"{draw.at_least}")
            pool += trained
        if draw.count > len(pool):
            raise ValueError(f"draw.count {draw.count} is more than the {len(pool)} trained members of "
                             f"{', '.join(draw.from_)}")
        if draw.count < draw.at_least * len(draw.from_):
            raise ValueError(f"draw.count {draw.count} is fewer than draw.at_least {draw.at_least} from each of the "
                             f"{len(draw.from_)} populations")
        rng = np.random.default_rng(draw.seed)
        picked: list[int] = []
        for label in draw.from_ if draw.at_least else []:  # at_least from each, then the rest from all left
            own = [k for k, (x, _) in enumerate(pool) if x == label]
            picked += [own[int(i)] for i in rng.choice(len(own), size=draw.at_least, replace=False)]
        left = [k for k in range(len(pool)) if k not in picked]
        picked += [left[int(i)] for i in rng.choice(len(left), size=draw.count - len(picked), replace=False)]
        for k in sorted(picked):
            label, member = pool[k]
            name = f"{label}:{member}"
            if name in self.policies:
                raise ValueError(f"the drawn policy {name!r} is also named in policies")
            self.policies[name] = f"{draw.from_[label]}#{member}"
            self.groups.setdefault(label, []).append(name)

    def matchups(self) -> list[tuple[Label, Label]]:
        if self.kind == "over_runs":  # it plays none: its experiments did
            return []
        if self.kind == "head_to_head":
            return [(self.subject_label, b) for b in self.opponents]
        return nash_matchups(list(self.policies), list(self.scored))

    def sides(self) -> dict[Label, str]:
        if self.kind == "over_runs":
            return {}
        if self.kind == "head_to_head":
            return {self.subject_label: str(self.subject), **self.opponents}
        return {**self.policies, **self.scored}


def nash_matchups(policies: list[Any], scored: list[Any]) -> list[tuple[Any, Any]]:
    """A Nash averaging's matchups: every pair of its policies, then each scored side against each policy."""
    return [*itertools.combinations(policies, 2), *((s, p) for s in scored for p in policies)]


def stored_experiment(data: dict[str, Any]) -> ExperimentConfig:
    """An experiment's configuration as the database stores it (`ExperimentConfig.model_dump`):
    its draw already made, so no population file is read again."""
    return ExperimentConfig.model_validate(data, context={"stored": True})


def load_experiment(path: str | Path) -> ExperimentConfig:
    return parse_experiment(read_toml(path), str(path))


def parse_experiment(data: dict[str, Any], source: str) -> ExperimentConfig:
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        raise UserError(f"{source}: {problems(exc, top='experiment')}") from None


# ------------------------------------------------------------------------------------ sides
@dataclass
class Entrant:
    """A side as played (``contender``) and as registered: its members' rows and the group its
    Nash-averaging score belongs to."""

    label: Label
    contender: Contender
    members: list[dict[str, Any]]  # register_policy keywords per member
    solver: str
    group: str

    @cached_property
    def fingerprint(self) -> str:
        return fingerprint(self.contender)


def fingerprint(contender: Contender) -> str:
    """The sha256 of what a side plays: its members' specs and weights, every file they name
    replaced by the file's sha256 (so a side moved to another folder keeps it), the weights of a
    flat policy by their tensors, and the shipped skills its drones run unless it names others."""
    import torch

    from workers.checkpoint import file_sha256, shipped_manifest

    def canonical(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(k): canonical(v) for k, v in sorted(value.items())}
        if isinstance(value, list | tuple):
            return [canonical(v) for v in value]
        if isinstance(value, torch.Tensor):
            array = value.detach().cpu().contiguous().numpy()
            return f"tensor {array.dtype} {list(array.shape)} {hashlib.sha256(array.tobytes()).hexdigest()}"
        if isinstance(value, str) and len(value) < 4096 and Path(value).is_file():
            return f"file {file_sha256(value)}"
        if value is None or isinstance(value, bool | int | float | str):
            return value
        return repr(value)

    skills = {name: entry.get("sha256") for name, entry in shipped_manifest()["skills"].items()}
    weights = [round(float(w), 12) for w in contender.weights]
    text = json.dumps({"states": canonical(contender.states), "weights": weights, "shipped_skills": skills},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def single_policy(ref: str) -> tuple[str, str | None]:
    """``FILE#NAME`` -> (FILE, NAME); anything else -> (ref, None)."""
    if "#" in ref and ref.split("#", 1)[0].endswith(".json"):
        path, name = ref.split("#", 1)
        return path, name
    return ref, None


def entrant(label: Label, ref: str, kind: str) -> Entrant:
    """A side of a head-to-head experiment (all of a population file), or one policy of a
    Nash-averaging experiment (one member of it)."""
    from workers.checkpoint import file_sha256

    path, name = single_policy(ref)
    if path.endswith(".json") and Path(path).is_file():
        return _from_population_file(label, path, name, whole=kind == "head_to_head" and name is None)
    if name is not None:
        raise UserError(f"{label}: {path!r} is not a population file; FILE#NAME names a member of one")
    if ref in BUILT_IN:
        row = {"name": label, "kind": "high_level", "meta": {"side": ref, "builtin": ref}}
        return Entrant(label, Contender(BUILT_IN[ref], [{"kind": ref}], [1.0]), [row], "fsp", label)
    if is_candidate_folder(ref):
        contender = candidate_side(ref)
        [spec] = contender.states
        behind = candidate_training(spec["path"])
        row = {"name": label, "kind": "high_level", "checkpoint_path": spec["path"],
               "checkpoint_sha256": file_sha256(spec["path"]),
               "meta": {"side": ref, "skills": spec["skills"],
                        **({"population_training_steps": behind} if behind is not None else {})}}
        return Entrant(label, contender, [row], "fsp", label)
    if not Path(ref).is_file():
        raise UserError(f"{label}: {ref!r} is not a side of an experiment: " + SIDE_HELP)
    contender = checkpoint_side(ref)  # reads the manifest once, refusing a skill's checkpoint
    policy_kind = "high_level" if contender.states[0].get("kind") == "high_level" else "flat"
    row = {"name": label, "kind": policy_kind, "checkpoint_path": str(Path(ref).resolve()),
           "checkpoint_sha256": file_sha256(ref), "meta": {"side": ref}}
    return Entrant(label, contender, [row], "fsp", label)


SIDE_HELP = ("a population.json (FILE#NAME: one member of it), a flat or high-level checkpoint path, a Stage III "
             "checkpoint folder (a refinement's candidate), or " + BUILT_IN_HELP)


def _from_population_file(label: Label, path: str, name: str | None, whole: bool) -> Entrant:
    from workers.population_file import load_population_side, read_population_file

    document, members = read_population_file(path)
    _, states, weights = load_population_side(path)
    rows = []
    for m in members:
        rows.append({"name": f"{label}:{m['name']}", "kind": m["kind"], "stage": m.get("stage"),
                     "checkpoint_path": m.get("path"), "checkpoint_sha256": m.get("sha256"),
                     "meta": {"side": f"{path}#{m['name']}", "env_steps": m.get("steps", 0),
                              "wall_time_s": m.get("wall_time_s", 0.0), "source_run": document.get("run"),
                              **({"population_training_steps": int(document["training"]["env_steps"])}
                                 if "training" in document else {}),
                              **({"builtin": m["builtin"]} if "builtin" in m else {})}})
    solver = document.get("solver") if document.get("solver") in SOLVERS else "fsp"
    group = str(document.get("population") or Path(path).parent.name)
    if whole:
        contender = Contender(f"population file {path}", states, weights)
        return Entrant(label, contender, rows, solver, group)
    names = [m["name"] for m in members]
    if name is None:
        k = max(range(len(members)), key=lambda i: (weights[i], i))  # the largest weight, the newest on a tie
    elif name in names:
        k = names.index(name)
    else:
        raise UserError(f"{label}: {path} has no member {name!r}; its members: {', '.join(names)}")
    contender = Contender(f"{names[k]} of {path}", [states[k]], [1.0])
    return Entrant(label, contender, [{**rows[k], "name": label}], solver, group)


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


# ---------------------------------------------------------------------------------- reading
def summary(engine: sa.Engine, name: str) -> dict[str, Any]:
    """An experiment's figures from the database: per matchup W/D/L with a 95% interval, the
    win rate's mean and spread over seeds, and (Nash averaging) the mixture and each policy's
    and group's win rate against it."""
    from league.store.models import NashEvaluation

    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == name)).first()
        if run is None or "experiment" not in run.config:
            raise UserError(f"no experiment named {name!r} in this database")
        config = stored_experiment(run.config["experiment"])
        done = [j for j in s.scalars(sa.select(Job).where(Job.run_id == run.id, Job.kind == JOB_KIND)
                                     .order_by(Job.id)) if j.state == "done"]
        matchups = []
        for a, b in config.matchups():
            rows = [j.result for j in done if (j.payload["a"], j.payload["b"]) == (a, b)]
            matchups.append({"a": a, "b": b, "seeds": len(rows), **over_seeds(rows),
                             "env_steps": sum(r["env_steps"] for r in rows),
                             "wall_s": round(sum(r["wall_s"] for r in rows), 1),
                             "reused": sum("reused_from" in r for r in rows),
                             "rally": _mean_rally([r["rally"] for r in rows])})
        populations = {p.name: p for p in s.scalars(sa.select(Population).where(Population.run_id == run.id))}
        sides = []
        for label, ref in config.sides().items():
            members = [m.policy for m in populations[label].members] if label in populations else []
            own = registry.own_env_steps(members)
            behind = [int(m.meta["population_training_steps"]) for m in members
                      if "population_training_steps" in m.meta]
            sides.append({"label": label, "side": ref, "members": len(members), "env_steps": own,
                          # all the training behind the side (its population file's, or its members' own)
                          "training_steps": max(behind, default=None) or _training_in_file(ref) or own,
                          "wall_time_s": round(sum(float(m.meta.get("wall_time_s", 0.0)) for m in members), 1),
                          "source_runs": sorted({m.meta["source_run"] for m in members if m.meta.get("source_run")})})
        out: dict[str, Any] = {"name": name, "run_id": run.id, "kind": config.kind, "status": run.status,
                               "config": run.config["experiment"], "matchups": matchups, "sides": sides,
                               "complete": len(done) == len(config.matchups()) * config.seeds}
        evaluation = s.scalars(sa.select(NashEvaluation).where(NashEvaluation.run_id == run.id)
                               .order_by(NashEvaluation.id.desc())).first()
        if evaluation is not None:
            names = {p.id: p.name for p in s.scalars(sa.select(Policy).where(Policy.run_id == run.id))}
            groups = {p.id: p.name.removeprefix("group:") for p in
                      s.scalars(sa.select(Population).where(Population.run_id == run.id))}
            payoff, weights = np.asarray(evaluation.payoff), np.asarray(evaluation.weights)
            against = (payoff @ weights + 1.0) / 2.0  # each policy's win rate against the mixture
            labels = [names[i] for i in evaluation.policy_ids]
            scored = {groups[int(pid)]: {**r, "member_labels": [names[m] for m in r["member_ids"]],
                                         "spread": _spread(against, evaluation.policy_ids, r["member_ids"])}
                      for pid, r in evaluation.results.items()}
            out["nash"] = {
                "evaluation_id": evaluation.id, "labels": labels, "weights": weights.tolist(),
                "win_rates": ((payoff + 1.0) / 2.0).tolist(), "against_mixture": against.tolist(),
                "groups": scored, "runs": over_runs(config.runs, scored),
            }
    if config.kind == "over_runs":
        parts = independent_runs(engine, config)
        out["over_runs"] = {"opponent": config.opponent, "parts": parts, **_mean_and_spread(parts)}
        out["complete"] = not any("problem" in p for p in parts)
    return out


def independent_runs(engine: sa.Engine, config: ExperimentConfig) -> list[dict[str, Any]]:
    """An over_runs experiment's parts, one per experiment it names: that experiment's matchup
    against the opponent label (its figures and both sides' budgets), or a ``problem`` saying
    why there is none yet."""
    parts: list[dict[str, Any]] = []
    for name in config.of:
        try:
            theirs = summary(engine, name)
        except UserError:
            parts.append({"experiment": name, "problem": "is no experiment in this database"})
            continue
        found = [m for m in theirs["matchups"] if m["b"] == config.opponent]
        sides = {x["label"]: x for x in theirs["sides"]}
        if theirs["kind"] != "head_to_head":
            parts.append({"experiment": name, "problem": f"is a {theirs['kind']} experiment; over_runs takes "
                                                         "head_to_head ones"})
        elif not found:
            parts.append({"experiment": name, "problem": f"has no matchup against {config.opponent!r}"})
        elif found[0]["a"] != config.subject_label:
            parts.append({"experiment": name, "problem": f"plays {found[0]['a']!r}, not subject_label "
                                                         f"{config.subject_label!r}"})
        elif not theirs["complete"]:
            parts.append({"experiment": name, "problem": "is not finished"})
        else:
            m = found[0]
            parts.append({"experiment": name, **{k: m[k] for k in (
                "a", "b", "wins", "draws", "losses", "win_rate", "ci95", "decisive_rate", "decisive_ci95",
                "episodes")}, "seeds": m["seeds"], "sides": {"a": sides[m["a"]], "b": sides[m["b"]]}})
    return parts


def _mean_and_spread(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The parts' win rates (draws as half, and decisive): mean and spread (the standard deviation
    over the runs) of those with figures."""
    played = [p for p in parts if "problem" not in p]
    if not played:
        return {"runs": 0}
    decisive = _mean_spread([p["decisive_rate"] for p in played])
    return {"runs": len(played), **_mean_spread([p["win_rate"] for p in played]),
            "decisive_mean": decisive["mean"], "decisive_spread": decisive["spread"]}


def _training_in_file(ref: str) -> int | None:
    """The environment steps a side's population file (or a Stage III candidate's chain) states
    for all the training behind it, for sides registered before their rows held it; None without
    a file or the figure."""
    if is_candidate_folder(ref):
        return candidate_training(Path(ref) / "high_level.pt")
    path = Path(single_policy(ref)[0])
    if path.suffix != ".json" or not path.is_file():
        return None
    try:
        return int(json.loads(path.read_text())["training"]["env_steps"])
    except (ValueError, KeyError, TypeError):
        return None


def over_runs(runs: dict[Label, list[Label]], groups: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each set of independent runs' win rates against the mixture, their mean and their spread
    (the standard deviation over the runs); a run the evaluation has no group for is left out."""
    out = {}
    for name, labels in runs.items():
        present = [x for x in labels if x in groups]
        rates = [float(groups[x]["win_rate"]) for x in present]
        if rates:
            out[name] = {"runs": present, "win_rates": rates, **_mean_spread(rates)}
    return out


def _mean_spread(rates: list[float]) -> dict[str, float]:
    """Win rates of independent runs: their mean and spread (the standard deviation over the runs)."""
    return {"mean": float(np.mean(rates)), "spread": _std(rates)}


def _spread(against: Any, policy_ids: list[int], members: list[int]) -> float:
    """The standard deviation of a group's members' win rates against the mixture (0 for one, or
    for a scored side outside the set)."""
    return _std([against[policy_ids.index(m)] for m in members if m in policy_ids])


def _std(rates: list[float]) -> float:
    """The sample standard deviation of win rates (0 for fewer than two)."""
    return float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0


def _mean_rally(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Each figure's mean over the rows that hold it (a share of no points is None, and left out)."""
    keys = sorted({k for r in rows for k, v in r.items() if isinstance(v, int | float)})
    held = {k: [r[k] for r in rows if isinstance(r.get(k), int | float)] for k in keys}
    return {k: round(sum(v) / len(v), 4) for k, v in held.items()}
