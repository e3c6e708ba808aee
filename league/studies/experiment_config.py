"""An experiment's configuration: one TOML preset (presets/experiments/) of a kind (`KINDS`),
read and checked (`load_experiment`, `parse_experiment`), and the pairs a Nash averaging plays.
`league.studies.experiments` runs it."""


from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import ConfigDict, Field, ValidationError, ValidationInfo, model_validator

from league.running.config import RunName
from sim.errors import UserError
from sim.tomlfiles import Seed, StrictModel, problems, read_toml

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

