"""The report's section of a league run: its members, its win-rate heatmap, its learning curves
(each training's win rate against the mixture per update), its Stage III refinements and skill
pool, and its compute budget beside the paper's."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import sqlalchemy as sa

from league.store.db import read_session
from league.store.models import Job, Population, Run
from league.studies.sections import (
    FAR_BELOW,
    PAPER_BEST_RESPONSE_MAX_STEPS,
    PAPER_REFINEMENT_STEPS,
    TRAIN_KINDS,
    Section,
    interval,
    percent,
)
from sim.errors import UserError


def league_section(engine: sa.Engine, s: Any, run: Run, out: Path, stem: str, files: list[Path],
                    budgets: list[str]) -> Section:
    from league.evaluation.matrix import load_counts
    from league.meta.heatmap import render_heatmap
    from league.store.registry import members_and_weights

    config = run.config
    section = Section(f"Training run: {run.name}")
    workers = config.get("workers", {})
    cpus = int(workers.get("rollout_workers", 1)) * int(workers.get("cpus_per_worker", 1))
    all_jobs = list(s.scalars(sa.select(Job).where(Job.run_id == run.id).order_by(Job.id)))
    train_jobs = [j for j in all_jobs if j.kind in TRAIN_KINDS and j.state == "done"]
    steps = sum(int((j.result or {}).get("env_steps", 0)) for j in train_jobs)
    cpu_s = sum(_job_s(j) * (cpus if j.kind != "matchup" else int(workers.get("cpus_per_worker", 1)))
                for j in all_jobs)
    wall = (run.finished_at - run.created_at).total_seconds() if run.finished_at else None
    population = config.get("population", {})
    section.lines += [
        f"Population {population.get('name')!r} ({population.get('kind')}, {population.get('solver')}, size "
        f"{population.get('size')}), status {run.status}.",
        f"Compute: {steps:,} environment steps of training; {cpu_s / 3600:.2f} CPU hours (each job's time x the "
        f"CPUs it held, {cpus} for a training)" + (f"; {wall / 60:.0f} minutes from start to end." if wall else "."),
        ""]
    _budget_sentences(run.name, config, train_jobs, budgets)
    for p in s.scalars(sa.select(Population).where(Population.run_id == run.id).order_by(Population.id)):
        members, weights = members_and_weights(s, p)
        if not members:
            continue
        section.lines += [f"| {p.name} member | kind | environment steps | wall time | weight |",
                          "|---|---|---|---|---|"]
        section.lines += [f"| {m.name} | {m.kind} | {int(m.meta.get('env_steps', 0)):,} | "
                          f"{float(m.meta.get('wall_time_s', 0.0)):.0f} s | {w:.3f} |"
                          for m, w in zip(members, weights, strict=True)]
        counts = load_counts(s, [m.id for m in members])
        if len(members) > 1:
            png = out.parent / f"{stem}-{run.name}-{p.name}-heatmap.png"
            png.write_bytes(render_heatmap(counts.win_rates(), [m.name for m in members],
                                           f"{run.name} / {p.name}: row policy's win rate"))
            files.append(png)
            section.lines += ["", f"![{p.name} heatmap]({png.name})"]
        section.lines.append("")
    refinements = [j for j in train_jobs if j.kind == "refine_skill"]
    for j in refinements:
        section.lines += [_refinement_sentence(j), ""]
    if refinements:
        section.lines += [*_refinement_table(refinements), "", *_pool_table(s, run.id, refinements), ""]
    if finished := _finish_sentence(engine, s, run):
        section.lines += [finished, ""]
    curves = learning_curves_png(run.name, train_jobs)
    if curves:
        png = out.parent / f"{stem}-{run.name}-curves.png"
        png.write_bytes(curves)
        files.append(png)
        section.lines += [f"![{run.name} learning curves]({png.name})", "",
                          "Learning curves: each trained policy's win rate against the mixture it trained against, "
                          "per update (points of its last collection)."]
    else:
        section.lines.append("No learning curves in the database for this run.")
    return section


def _finish_sentence(engine: sa.Engine, s: Any, run: Run) -> str | None:
    """The run's Stage III population against its own Stage II, as its ``[finish]`` played it
    (`league.studies.finish.finish_experiment`), when the database holds that experiment."""
    from league.running.config import parse_config
    from league.studies.experiment_summary import summary
    from league.studies.finish import finish_experiment

    try:
        planned = finish_experiment(parse_config(run.config, f"run {run.name!r}"), Path("."))
    except UserError:  # a configuration this version no longer reads
        return None
    if planned is None or s.scalars(sa.select(Run.id).where(Run.name == planned["name"])).first() is None:
        return None
    report = summary(engine, planned["name"])
    played = [m for m in report["matchups"] if m["win_rate"] is not None]
    if not played:
        return None
    [m] = played
    what = "" if report["complete"] else f" (incomplete: {m['seeds']} of {planned['seeds']} seeds)"
    return (f"Its Stage III against its own Stage II ({m['a']} against {m['b']}, experiment {planned['name']!r}, "
            f"{planned['episodes']} episodes x {planned['seeds']} seeds{what}): {m['wins']} / {m['draws']} / "
            f"{m['losses']}, {percent(m['win_rate'])} {interval(m['ci95'])} draws as half, "
            f"{percent(m['decisive_rate'])} {interval(m['decisive_ci95'])} decisive.")


def _refinement_table(refinements: list[Job]) -> list[str]:
    """Each refined skill before and after: its job, steps, best checkpoint against what it
    trained against, whether it was kept, and its Stage I figures beside the shipped skill's."""
    lines = ["| refined skill | job | environment steps (updates) | best checkpoint: update, win rate | kept | "
             "Stage I success: shipped / refined | legal hits landing in the other court: shipped / refined |",
             "|---|---|---|---|---|---|---|"]
    for job in refinements:
        r = job.result or {}
        for skill in r.get("skills", []):
            f = (r.get("stage1") or {}).get(skill, {})
            court = f.get("in_court") or {}
            lines.append(
                f"| {skill} | {job.id} | {int(r.get('env_steps', 0)):,} ({r.get('updates', '-')}"
                f"{', stopped early' if r.get('stopped_early') else ''}) | {r.get('best_update', '-')}, "
                f"{percent(r.get('best_win_rate'))} | {'yes' if r.get('kept') else 'no'} | "
                f"{percent(f.get('shipped'))} / {percent(f.get('refined'))} | "
                + (f"{percent(court.get('shipped'))} / {percent(court.get('refined'))}" if court else "-") + " |")
    return lines


def _pool_table(s: Any, run_id: int, refinements: list[Job]) -> list[str]:
    """The run's skill pool at each step: per version, the options of each role's head (a refined
    network by its key, skill@sha256 prefix), and the kept refinement it came from."""
    from league.store.models import Policy, SkillPoolVersion
    from sim.spec import ROLES

    versions = list(s.scalars(sa.select(SkillPoolVersion).where(SkillPoolVersion.run_id == run_id)
                              .order_by(SkillPoolVersion.version)))
    names = {p.id: p.name.removeprefix("skill-") for p in s.scalars(sa.select(Policy).where(
        Policy.run_id == run_id, Policy.kind == "skill"))}
    lines = [f"| skill pool version | from | {' | '.join(ROLES)} | head sizes |",
             "|---|---|" + "---|" * len(ROLES) + "---|"]
    for v in versions:
        kept = [j for j in refinements
                if (j.result or {}).get("kept") and j.result.get("skill_pool_version") == v.version]
        came = "; ".join(f"job {j.id} kept {', '.join(j.result['keys'][k] for k in sorted(j.result['keys']))}"
                         for j in kept) or ("the shipped skills" if v is versions[0] else "-")
        heads = [[names.get(e.policy_id, e.skill) for e in v.entries if e.role == role] for role in ROLES]
        lines.append(f"| {v.version} | {came} | " + " | ".join(", ".join(h) for h in heads)
                     + f" | {', '.join(str(len(h)) for h in heads)} |")
    return ["The skill pool at each step (a kept Serve or Receive replaces the team's network and leaves the pool "
            "as it is):", "", *lines]


def _refinement_sentence(job: Job) -> str:
    """A Stage III refinement job in words: its budget, its opponents, its checkpoints against
    them, whether it was kept, and its skills on their Stage I tasks beside the shipped ones."""
    r = job.result or {}
    points = ", ".join(f"update {c['update']}: {percent(c['win_rate'])}" for c in r.get("checkpoints", []))
    kept_before = sum(1 for o in r.get("opponents", []) if o.get("skills"))
    against = (f"the league (Stage II and {kept_before} kept candidate{'s' if kept_before > 1 else ''})"
               if kept_before else "Stage II")
    updates = f" in {r['updates']} updates" if r.get("updates") else ""
    early = ", stopped early: its training win rate had flattened" if r.get("stopped_early") else ""
    text = (f"Stage III refinement of {', '.join(r.get('skills', []))} (job {job.id}, "
            f"{int(r.get('env_steps', 0)):,} environment steps{updates}{early}): its checkpoints against {against} "
            f"{points}; the best {percent(r.get('best_win_rate'))}, "
            f"{'kept' if r.get('kept') else 'not kept'} (threshold {percent(r.get('threshold'))}).")
    stage1 = r.get("stage1") or {}
    if stage1:
        text += " On its Stage I task (success rate): " + "; ".join(
            f"{skill} shipped {percent(f['shipped'])}, refined {percent(f['refined'])} ({f['episodes']} episodes)"
            + (f", its legal hits landing in the other court shipped {percent(f['in_court']['shipped'])}, "
               f"refined {percent(f['in_court']['refined'])}" if f.get("in_court") else "")
            for skill, f in stage1.items()) + "."
    return text


def _job_s(job: Job) -> float:
    """A job's time: from its last claim to its end, or the training time its result states when
    that is longer (a training resumed in a later process counts its time before as well)."""
    held = 0.0
    if job.claimed_at is not None and job.finished_at is not None:
        held = (job.finished_at - job.claimed_at).total_seconds()
    return max(held, float((job.result or {}).get("wall_time_s") or 0.0), 0.0)


def _budget_sentences(name: str, config: dict[str, Any], train_jobs: list[Job], budgets: list[str]) -> None:
    population = config.get("population", {})
    if population.get("kind") == "high_level":
        most = int(config.get("high_level", {}).get("max_steps", PAPER_BEST_RESPONSE_MAX_STEPS))
        if FAR_BELOW * most <= PAPER_BEST_RESPONSE_MAX_STEPS:
            budgets.append(f"{name}: each best response stops by {most:,} environment steps, where the paper allows "
                           f"{PAPER_BEST_RESPONSE_MAX_STEPS:,} ({PAPER_BEST_RESPONSE_MAX_STEPS / most:.0f}x more).")
    stage3 = config.get("stage3", {})
    if stage3.get("skills"):
        steps = int(stage3.get("updates", 0)) * int(stage3.get("rollout_steps", 0)) * int(stage3.get("games", 0))
        if steps and FAR_BELOW * steps <= PAPER_REFINEMENT_STEPS:
            budgets.append(f"{name}: a Stage III refinement gets {steps:,} environment steps, the paper's "
                           f"{PAPER_REFINEMENT_STEPS:,} ({PAPER_REFINEMENT_STEPS / steps:.0f}x more).")
    if population.get("kind") == "flat":
        steps = sum(int((j.result or {}).get("env_steps", 0)) for j in train_jobs)
        budgets.append(f"{name}: {steps:,} environment steps of training in all, over "
                       f"{len(train_jobs)} members.")


def learning_curves_png(name: str, train_jobs: list[Job]) -> bytes | None:
    """The PNG of each finished training job's learning curve (win rate against the mixture it
    trained against, per update), or None when no job recorded one."""
    series = {f"{job.kind} {job.payload.get('generation', '') or ', '.join(job.payload.get('skills', []))} "
              f"(job {job.id})": points for job in train_jobs if (points := curve_points(job))}
    return curves_png(f"{name}: learning curves", series) if series else None


def run_learning_curves_png(engine: sa.Engine, run_name: str) -> bytes | None:
    """`learning_curves_png` of the named run's finished training jobs, read from the database."""
    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == run_name)).first()
        if run is None:
            return None
        jobs = list(s.scalars(sa.select(Job).where(Job.run_id == run.id, Job.kind.in_(TRAIN_KINDS),
                                                   Job.state == "done").order_by(Job.id)))
        return learning_curves_png(run.name, jobs)


def curve_points(job: Job) -> list[tuple[float, float]]:
    """A training job's learning curve, (environment steps, win rate) per update with a win rate."""
    return [(c[0], c[1]) for c in (job.result or {}).get("curve") or [] if c[1] is not None]


def curves_png(title: str, series: dict[str, list[tuple[float, float]]]) -> bytes:
    from league.meta.heatmap import render_curves

    return render_curves(series, title, "environment steps of its training", "win rate against the mixture")


