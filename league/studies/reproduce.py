"""`hcsp reproduce`: the paper's tables from nothing, through one league database.

A plan (`presets/reproduce.toml`) lists steps in order: league runs (each a preset, with the
populations to export when it is done), experiments, and the report. The command prints the plan
up front (each step, its environment steps and its estimated CPU hours on this machine, and
whether the database already holds it), then runs what is not done, one step at a time, each as
its own `hcsp` process, so a step that fails stops the plan with that step's own error.

It resumes: a league run resumes from its database, an experiment plays only what is missing, an
export is written again from the database. The live database (`db`, SQLite by default) is copied,
consistently, to `snapshot` (a file that git can commit) every few minutes and after every step;
on a machine where the live database is absent, the snapshot is where it starts from. So a kill,
or a move to another machine with what was committed, loses at most the step's unfinished job.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Literal

import sqlalchemy as sa
from pydantic import Field, ValidationError, model_validator

from league.store.db import open_database, read_session, sqlite_file
from sim.errors import UserError
from sim.tomlfiles import StrictModel, problems, read_toml

# Rates measured on the 2-core machines this project runs on (docs/experiments.md), for the plan's
# estimates only: environment steps per CPU second of a league run's training, by kind.
STEPS_PER_CPU_S = {"flat": 700.0, "high_level": 3_800.0, "stage3": 2_000.0, "skill": 4_000.0}
EPISODES_PER_CPU_S = 2.0  # evaluation: points per CPU second (a point lasts 1-15 s of game time)
SNAPSHOT_EVERY_S = 300.0


class Export(StrictModel):
    """A population of the finished run written to `out`, or with `candidate` the candidate of its
    last kept Stage III refinement (`hcsp league export --candidate`)."""

    population: str | None = Field(None, min_length=1)
    candidate: bool = False
    out: str = Field(min_length=1)

    @model_validator(mode="after")
    def _one(self) -> Export:
        if self.candidate == (self.population is not None):
            raise ValueError(f"an export names a population or sets candidate = true, not both and not neither "
                             f"(population {self.population!r}, candidate {self.candidate})")
        return self

    def argv(self) -> list[str]:
        return ["--candidate"] if self.candidate else [str(self.population)]


class Step(StrictModel):
    kind: Literal["league", "experiment", "skill"]
    preset: str | None = None  # a league or experiment preset; a skill's PPO config (optional)
    artifacts: str | None = None  # league: the run's artifact folder (commit it to resume elsewhere)
    exports: list[Export] = []  # league: populations written when the run is done
    skill: str | None = None  # skill: its name (Stage I, trained into runs/skills/NAME)
    steps: int = Field(20_000_000, ge=1)  # skill: environment steps

    @model_validator(mode="after")
    def _named(self) -> Step:
        if self.kind == "skill" and not self.skill:
            raise ValueError("a skill step names its skill (skill = \"set\")")
        if self.kind != "skill" and not self.preset:
            raise ValueError(f"a {self.kind} step names its preset")
        return self


class Plan(StrictModel):
    db: str = "sqlite:///runs/results.db"
    snapshot: str | None = "checkpoints/league/results.db"
    report_out: str = "docs/results.md"
    report_runs: list[str] = []
    steps: list[Step] = Field(min_length=1)


def load_plan(path: str | Path) -> Plan:
    try:
        plan = Plan.model_validate(read_toml(path, "plan"))
    except ValidationError as exc:
        raise UserError(f"{path}: {problems(exc, top='plan')}") from None
    missing = [s.preset for s in plan.steps if s.preset and not Path(s.preset).is_file()]
    if missing:
        raise UserError(f"{path}: preset files not found: {', '.join(missing)}")
    return plan


# ------------------------------------------------------------------------------ estimates
def league_estimate(config: Any) -> tuple[int, float]:
    """(environment steps, CPU hours) of a league run, planned from its config at its limits: a
    flat run's members x updates x steps per update; a Stage II run's best responses at their
    maximum steps; a Stage III run's refinements and its grown pool's high level at its maximum
    (its Stage II members imported); and the evaluation episodes."""
    w, p = config.workers, config.population
    if p.kind == "flat":
        steps = p.size * config.train.iterations * config.train.rollout_steps * w.rollout_workers * w.games_per_worker
        kind = "flat"
    elif config.stage3.skills:
        s3 = config.stage3
        steps = len(s3.skills) * s3.updates * s3.rollout_steps * s3.games + config.high_level.max_steps
        kind = "stage3"
    else:
        steps = 0 if p.start_from else (p.size - 1) * config.high_level.max_steps  # the random member is free
        kind = "high_level"
    cpu_s = steps / STEPS_PER_CPU_S[kind] + config.evaluation.budget_episodes / EPISODES_PER_CPU_S
    return steps, cpu_s / 3600


def planned_experiment(path: str, load: Any, earlier: dict[str, set] | None = None) -> tuple[str, int, float]:
    """(name, points, CPU hours) of an experiment preset; one that draws its policies from
    populations earlier steps export is planned from its draw's count before they exist. Matchups
    that an experiment its ``reuse`` names plans with the same sides (in ``earlier``: each planned
    experiment's matchup keys, which this adds to) are not counted."""
    name, keys, how = planned_matchups(path, load)
    if earlier is not None:
        taken = set().union(*(earlier.get(str(x), set()) for x in how["reuse"]))
        earlier[name] = set(keys)
        keys = [k for k in keys if k not in taken]
    points = len(keys) * how["episodes"] * how["seeds"]
    return name, points, points / EPISODES_PER_CPU_S / 3600


def planned_matchups(path: str, load: Any) -> tuple[str, list[tuple], dict[str, Any]]:
    """(name, a key per matchup: its two sides, episodes and games, and its episodes, seeds and
    reuse). A draw whose populations are not exported yet stands for its policies by the draw and
    their place in it."""
    from league.studies.experiment_config import ExperimentConfig, nash_matchups

    raw = read_toml(path)
    try:
        config = load(path)
    except UserError:
        draw = raw.get("draw") if isinstance(raw.get("draw"), dict) else None
        sources = draw.get("from", {}) if draw else {}
        if not sources or all(Path(str(f)).is_file() for f in sources.values()):
            raise  # not a draw waiting for its populations: the preset's own error
        drawn = json.dumps({k: draw.get(k) for k in ("count", "seed", "at_least", "from")}, sort_keys=True)
        policies = [str(v) for v in raw.get("policies", {}).values()]
        policies += [f"drawn {k} of {drawn}" for k in range(int(draw.get("count", 0)))]
        pairs = nash_matchups(policies, [str(x) for x in raw.get("scored", {}).values()])
        name = str(raw.get("name"))
        field = ExperimentConfig.model_fields  # the preset's value, else the experiment's default
        how = {k: int(raw.get(k, field[k].default)) for k in ("episodes", "seeds", "games")}
        how["reuse"] = [str(x) for x in raw.get("reuse", [])]
    else:
        sides = config.sides()
        pairs = [(sides[a], sides[b]) for a, b in config.matchups()]
        name = config.name
        how = {"episodes": config.episodes, "seeds": config.seeds, "games": config.games, "reuse": config.reuse}
    return name, [matchup_key(a, b, how["episodes"], how["games"]) for a, b in pairs], how


def matchup_key(a: str, b: str, episodes: int, games: int) -> tuple:
    """A planned matchup's key: its two sides (a population file by its absolute path, so that a
    relative and an absolute name of one file agree), episodes and games."""
    def side(ref: str) -> str:
        path, _, member = ref.partition("#")
        return str(Path(path).resolve()) + (f"#{member}" if member else "") if path.endswith(".json") else ref

    return side(a), side(b), episodes, games


# ------------------------------------------------------------------------------ state
def _run_status(engine: sa.Engine, name: str) -> str | None:
    from league.store.models import Run

    with read_session(engine) as s:
        return s.scalars(sa.select(Run.status).where(Run.name == name)).first()


def _skill_state(last: Path, steps: int) -> str:
    from workers.checkpoint import read_manifest

    if not last.is_file():
        return "to do"
    manifest, _ = read_manifest(last)
    return "done" if int(manifest.get("steps", 0)) >= steps else "started"


def describe(plan: Plan, engine: sa.Engine | None) -> list[dict[str, Any]]:
    """Each step with its run name, planned work and state (done, started, to do)."""
    from league.running.config import load_config
    from league.studies.experiment_config import load_experiment
    from league.studies.finish import finish_experiment

    rows = []
    planned: dict[str, set] = {}  # each experiment's matchups, for those that reuse its games
    for step in plan.steps:
        if step.kind == "league":
            config = load_config(step.preset)
            name, (work, hours) = config.run.name, league_estimate(config)
            unit = "environment steps"
            finish = finish_experiment(config, Path(step.artifacts) if step.artifacts else config.artifact_dir())
            if config.finish.enabled and finish is not None:  # its Stage III against Stage II, for `reuse`
                planned[finish["name"]] = {matchup_key(finish["subject"], b, finish["episodes"], finish["games"])
                                           for b in finish["opponents"].values()}
        elif step.kind == "experiment":
            name, work, hours = planned_experiment(step.preset, load_experiment, planned)
            unit = "points"
        else:
            name, work, unit = f"skill-{step.skill}", step.steps, "environment steps"
            hours = step.steps / STEPS_PER_CPU_S["skill"] / 3600
        if step.kind == "skill":  # its folder's last.pt says how far it trained
            state = _skill_state(Path("runs/skills") / str(step.skill) / "last.pt", step.steps)
        else:
            status = _run_status(engine, name) if engine is not None else None
            exported = all((Path(e.out) / "population.json").is_file() for e in step.exports)
            state = "done" if status == "done" and exported else ("started" if status else "to do")
        rows.append({"step": step, "name": name, "work": work, "unit": unit, "cpu_hours": hours, "state": state})
    return rows


def print_plan(rows: list[dict[str, Any]], stage1: bool) -> None:
    total = sum(r["cpu_hours"] for r in rows if r["state"] != "done" and (stage1 or r["step"].kind != "skill"))
    print(f"plan: {len(rows)} steps; to run: {total:.1f} CPU hours (estimated from this machine's rates)")
    width = max((len(r["name"]) for r in rows), default=0)
    for k, r in enumerate(rows, 1):
        skipped = r["step"].kind == "skill" and not stage1
        state = "skipped (the shipped skills; --stage1 trains them)" if skipped else r["state"]
        print(f"  {k:>2}. {r['step'].kind:<10} {r['name']:<{width}} {r['work']:>12,} {r['unit']:<17} "
              f"{r['cpu_hours']:>5.2f} CPU h  {state}")


# ------------------------------------------------------------------------------ the database
def snapshot(live: Path, to: Path) -> None:
    """A consistent copy of a live SQLite database (the backup API) in rollback-journal mode, so
    the single file is the whole database; written beside and renamed, never half a file."""
    part = to.with_name(to.name + ".part")
    part.unlink(missing_ok=True)
    src, dst = sqlite3.connect(live, timeout=60), sqlite3.connect(part)
    try:
        src.backup(dst)
        dst.execute("PRAGMA journal_mode=DELETE")
    finally:
        dst.close()
        src.close()
    os.replace(part, to)


def start_from_snapshot(plan: Plan) -> str | None:
    """Copies the snapshot to the live database when the live one is absent; says so."""
    live = sqlite_file(plan.db)
    if live is None or plan.snapshot is None or live.exists() or not Path(plan.snapshot).is_file():
        return None
    live.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(plan.snapshot, live)
    return f"started {live} from the snapshot {plan.snapshot}"


class Snapshots:
    """Copies the live database to the snapshot every `every_s` seconds, on a thread, and on demand."""

    def __init__(self, plan: Plan, every_s: float = SNAPSHOT_EVERY_S) -> None:
        self.live, self.to = sqlite_file(plan.db), None if plan.snapshot is None else Path(plan.snapshot)
        self.every_s, self.stop = every_s, threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True, name="snapshots")

    def __enter__(self) -> Snapshots:
        if self.live is not None and self.to is not None:
            self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join()
        self.now()

    def now(self) -> None:
        if self.live is not None and self.to is not None and self.live.exists():
            snapshot(self.live, self.to)

    def _loop(self) -> None:
        while not self.stop.wait(self.every_s):
            self.now()


# ------------------------------------------------------------------------------ running
def commands(step: Step, name: str, db: str) -> list[list[str]]:
    """The `hcsp` command lines of one step."""
    if step.kind == "league":
        run = ["league", "run", step.preset, "--db", db, *(["--artifacts", step.artifacts] if step.artifacts else [])]
        return [run, *(["league", "export", *e.argv(), "--run", name, "--db", db, "--out", e.out]
                       for e in step.exports)]
    if step.kind == "experiment":
        return [["eval", "experiment", step.preset, "--db", db]]
    return [["train", "skill", str(step.skill), "--steps", str(step.steps),
             *(["--config", step.preset] if step.preset else [])]]


def _refresh(engine: sa.Engine, rows: list[dict[str, Any]]) -> None:
    """A finished experiment's preset may have changed what only the report shows (a conclusion,
    the paper's figure): the database is brought up to it, so the report the plan writes shows it."""
    from league.studies.experiment_config import load_experiment
    from league.studies.experiments import refresh_presentation

    for k, row in enumerate(rows, 1):
        if row["state"] != "done" or row["step"].kind != "experiment":
            continue
        preset = row["step"].preset
        try:
            if refresh_presentation(engine, load_experiment(preset)):
                print(f"[{k}/{len(rows)}] {row['name']}: done; what only the report shows (paper, conclusions, "
                      f"notes, tables) brought up to {preset}", flush=True)
        except UserError as exc:  # a done step is not run again: say why its preset was not read, and go on
            print(f"[{k}/{len(rows)}] {row['name']}: done, but {preset} was not brought into the database: {exc}",
                  flush=True)


def run_plan(plan: Plan, stage1: bool = False, dry_run: bool = False,
             hcsp: list[str] | None = None, every_s: float = SNAPSHOT_EVERY_S) -> int:
    hcsp = hcsp or [sys.executable, "-m", "league.cli"]
    if note := start_from_snapshot(plan):
        print(note)
    live = sqlite_file(plan.db)
    if dry_run:  # reads only: a database that is not there is not made
        engine = None if live is not None and not live.exists() else open_database(plan.db, create=False)
    else:
        if live is not None:
            live.parent.mkdir(parents=True, exist_ok=True)
        engine = open_database(plan.db)
    try:
        rows = describe(plan, engine)
        print_plan(rows, stage1)
        if not dry_run:
            _refresh(engine, rows)
    finally:
        if engine is not None:
            engine.dispose()
    if dry_run:
        return 0
    with Snapshots(plan, every_s) as snaps:
        for k, r in enumerate(rows, 1):
            if r["state"] == "done" or (r["step"].kind == "skill" and not stage1):
                continue
            began = time.perf_counter()
            for argv in commands(r["step"], r["name"], plan.db):
                print(f"\n[{k}/{len(rows)}] hcsp {' '.join(argv)}", flush=True)
                code = subprocess.call([*hcsp, *argv])
                if code != 0:
                    snaps.now()
                    raise UserError(f"step {k} ({r['name']}) stopped: `hcsp {' '.join(argv)}` exited {code}; "
                                    "run `hcsp reproduce` again to resume from there")
            snaps.now()
            print(f"[{k}/{len(rows)}] {r['name']} done in {(time.perf_counter() - began) / 60:.1f} min", flush=True)
        if plan.report_runs:
            argv = ["report", *plan.report_runs, "--db", plan.db, "--out", plan.report_out, "--record"]
            print(f"\nhcsp {' '.join(argv)}", flush=True)
            if (code := subprocess.call([*hcsp, *argv])) != 0:
                raise UserError(f"the report stopped: `hcsp {' '.join(argv)}` exited {code}")
    return 0
