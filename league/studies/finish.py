"""What `hcsp league run` does once a run is done, when its config has a `[finish]` section.

It exports each population to ARTIFACTS/populations/NAME/population.json, draws each
population's win-rate heatmap (ARTIFACTS/heatmap-NAME.png), plays the Stage III population
against the Stage II one with the head-to-head protocol (`hcsp eval matchup`; the result in
ARTIFACTS/head_to_head.json) and a few points of it as MCAP replays (ARTIFACTS/replays/
head_to_head/), and prints a summary: what ran, the figures, where every file is, the next
commands. The summary is kept in ARTIFACTS/summary.json; a second `hcsp league run` of a
finished run prints it again and says how to start a fresh one.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from league.evaluation.outcomes import point_ends_text
from league.running.config import LeagueConfig
from league.store import registry
from league.store.models import Job, Run, SkillPoolVersion
from sim.options import REFINABLE

SUMMARY = "summary.json"


def summary_path(config: LeagueConfig) -> Path:
    return config.artifact_dir() / SUMMARY


def exported_population_file(artifacts: Path, population: str) -> Path:
    """Where a finished run's population is exported: ARTIFACTS/populations/NAME/population.json."""
    return artifacts / "populations" / population / "population.json"


def finish_experiment(config: LeagueConfig, artifacts: Path) -> dict[str, Any] | None:
    """The head-to-head experiment a finished Stage III run plays (its Stage III population against
    its Stage II one, exported under ``artifacts``), as an experiment preset's keys; None for a run
    that refines no skill. An experiment preset that names it in ``reuse`` copies its games."""
    if not config.stage3.skills:
        return None
    f, stage2, stage3 = config.finish, config.population.name, config.stage3.population
    return {"name": f"{config.run.name}-{stage3}-vs-{stage2}", "kind": "head_to_head", "episodes": f.episodes,
            "seeds": f.seeds, "seed": config.run.seed, "games": f.games,
            "subject": str(exported_population_file(artifacts, stage3)), "subject_label": stage3,
            "opponents": {stage2: str(exported_population_file(artifacts, stage2))}, "paper": {stage2: "71.5 +- 8.0%"}}


def finish_run(config: LeagueConfig, url: str, db_arg: str | None, config_path: str) -> dict[str, Any]:
    """Exports, heatmaps, the Stage III vs Stage II head-to-head and its replays; returns the summary."""
    from league.evaluation.matrix import load_counts
    from league.meta.heatmap import render_heatmap
    from league.running.matchup import Contender, play_matchup
    from league.running.population_files import export_population
    from league.store.db import open_database, read_session
    from league.studies.experiment_config import parse_experiment
    from league.studies.experiments import run_experiment
    from workers.population_file import load_population_side

    f = config.finish
    began = time.perf_counter()
    artifacts = config.artifact_dir()
    engine = open_database(url)
    populations: dict[str, dict[str, Any]] = {}
    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == config.run.name)).one()
        run_info = {"name": run.name, "id": run.id, "status": run.status}
        names = [p.name for p in run.populations]
        for population in run.populations:
            members, weights = registry.members_and_weights(s, population)
            counts = load_counts(s, [m.id for m in members])
            rates = counts.win_rates() if len(members) > 1 else np.full((len(members), len(members)), np.nan)
            heatmap = artifacts / f"heatmap-{population.name}.png"
            heatmap.write_bytes(render_heatmap(rates, [m.name for m in members], f"{population.name}: win rates"))
            populations[population.name] = {
                "members": [{"name": m.name, "stage": m.stage, "weight": round(float(w), 4),
                             "env_steps": m.meta.get("env_steps", 0), "win_rate_when_joining": m.meta.get("win_rate")}
                            for m, w in zip(members, weights, strict=True)],
                "heatmap": str(heatmap)}
        refinements = [{"skills": j.payload["skills"], **{k: (j.result or {}).get(k) for k in
                                                          ("kept", "best_win_rate", "keys", "checkpoints")}}
                       for j in s.scalars(sa.select(Job).where(Job.run_id == run.id,
                                                                         Job.kind == "refine_skill",
                                                                         Job.state == "done"))]
        env_steps = sum(int((j.result or {}).get("env_steps", 0)) for j in s.scalars(
            sa.select(Job).where(Job.run_id == run.id, Job.state == "done")))
        pool_versions = [v.version for v in s.scalars(sa.select(SkillPoolVersion).where(
            SkillPoolVersion.run_id == run.id))]
    for name in names:
        if populations[name]["members"]:
            file = exported_population_file(artifacts, name)
            export_population(engine, name, file.parent, run=config.run.name)
            populations[name]["population_file"] = str(file)
    head_to_head = None
    stage2, stage3 = config.population.name, config.stage3.population
    planned = finish_experiment(config, artifacts)
    if planned is not None and populations.get(stage3, {}).get("members"):
        # an experiment run of its own in the database (`league.studies.experiments`), so that the report
        # and the API see it and a killed finish resumes it
        experiment = parse_experiment(planned, f"{config_path} [finish]")
        report = run_experiment(experiment, engine)
        [matchup] = report["matchups"]
        replays = artifacts / "replays" / "head_to_head"
        if f.replay_points:
            a = Contender(*load_population_side(populations[stage3]["population_file"]))
            b = Contender(*load_population_side(populations[stage2]["population_file"]))
            play_matchup(a, b, f.replay_points, 1, config.run.seed + 1000, f.games, replays=replays)
        head_to_head = {"a": stage3, "b": stage2, "episodes": f.episodes, "seeds": f.seeds,
                        "experiment": experiment.name,
                        **{k: matchup[k] for k in ("wins", "draws", "losses", "win_rate", "ci95", "decisive_rate",
                                                   "decisive_ci95", "point_ends", "rally")},
                        "replays": str(replays) if f.replay_points else None}
        (artifacts / "head_to_head.json").write_text(json.dumps(report, indent=1) + "\n")
    db = f" --db {db_arg}" if db_arg else ""
    summary = {"run": run_info, "config": config_path, "database": url, "artifacts": str(artifacts),
               "populations": populations, "refinements": refinements, "skill_pool_versions": pool_versions,
               "head_to_head": head_to_head, "training_env_steps": env_steps,
               "finish_wall_s": round(time.perf_counter() - began, 1),
               "next": [f"hcsp league show{db}", f"hcsp api{db}   # then open http://127.0.0.1:8000/ (the dashboard)",
                 *([f"hcsp report {config.run.name} {head_to_head['experiment']}{db} --out "
                    f"{artifacts / 'results.md'}"] if head_to_head else []),
                        *([f"hcsp replay plot {next(iter(sorted(Path(head_to_head['replays']).glob('*.mcap'))), '')}"
                           f" --out point.png"] if head_to_head and head_to_head["replays"] else []),
                        *(f"hcsp eval matchup {p['population_file']} bot --episodes 500 --seeds 3"
                          for p in populations.values() if p.get("population_file"))]}
    summary_path(config).write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def print_summary(summary: dict[str, Any], wall_s: float | None = None) -> None:
    """The summary as a few plain tables on stdout."""
    run = summary["run"]
    print(f"\nrun {run['name']!r} ({run['status']}), config {summary['config']}"
          + (f", {wall_s:.0f} s" if wall_s is not None else ""))
    print(f"  database   {summary['database']}\n  artifacts  {summary['artifacts']}")
    print(f"  training   {summary['training_env_steps']:,} environment steps in finished jobs")
    for name, p in summary["populations"].items():
        print(f"\npopulation {name}: {len(p['members'])} members   heatmap {p['heatmap']}")
        if p.get("population_file"):
            print(f"  exported   {p['population_file']}")
        print(f"  {'member':<34} {'stage':>5} {'weight':>7} {'env steps':>12} {'joined at':>9}")
        for m in p["members"]:
            joined = "" if m["win_rate_when_joining"] is None else f"{m['win_rate_when_joining']:.3f}"
            print(f"  {m['name']:<34} {m['stage'] or '':>5} {m['weight']:>7.3f} {m['env_steps']:>12,} {joined:>9}")
    for r in summary["refinements"]:
        rates = ", ".join(f"{c['update']}: {c['win_rate']:.3f}" for c in r.get("checkpoints") or [])
        grew = any(skill in REFINABLE for skill in r["skills"])
        kept = ("kept: the pool grew" if grew else "kept: it replaces the team's network") if r["kept"] else \
            "not kept (below the threshold)"
        print(f"\nrefined {'+'.join(r['skills'])}: checkpoints' win rates vs its opponents {{{rates}}}; best "
              f"{r['best_win_rate']:.3f}, {kept}")
    print(f"skill pool versions: {summary['skill_pool_versions']}")
    h = summary["head_to_head"]
    if h:
        print(f"\n{h['a']} vs {h['b']}: win rate {h['win_rate']:.3f} [{h['ci95'][0]:.3f}, {h['ci95'][1]:.3f}] "
              f"draws as half, {h['decisive_rate']:.3f} [{h['decisive_ci95'][0]:.3f}, {h['decisive_ci95'][1]:.3f}] "
              f"decisive ({h['wins']}/{h['draws']}/{h['losses']} w/d/l over {h['episodes']} episodes x {h['seeds']} "
              f"seeds; experiment {h['experiment']!r} in the database)")
        print(f"  points ended: {point_ends_text(h['point_ends'], h['a'], h['b'])}")
        if h["replays"]:
            print(f"  replays    {h['replays']}")
    print("\nnext (in a shell with the virtual environment active: `source .venv/bin/activate`, or call "
          "`.venv/bin/hcsp`):")
    for command in summary["next"]:
        print(f"  {command}")


def completed_summary(config: LeagueConfig, url: str) -> dict[str, Any] | None:
    """The kept summary of this run when the database says it is done, else None."""
    from league.store.db import open_database, read_session

    path = summary_path(config)
    if not path.exists():
        return None
    from sim.errors import UserError

    try:
        engine = open_database(url, create=False)
    except UserError:  # no database yet: nothing is complete
        return None
    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == config.run.name)).first()
        done = run is not None and run.status == "done"
    engine.dispose()
    return json.loads(path.read_text()) if done else None
