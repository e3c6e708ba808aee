"""The results report: `hcsp report RUN... --out docs/results.md`, written from the database alone.

For each named run it reads what the league recorded: an experiment (`league.studies.experiments`)
gives its head-to-head table or its Nash averaging (heatmap, weights, each policy and group
against the mixture); a league run gives its members, its win-rate heatmap, its learning curves
(win rate against the mixture per update, from the training jobs' results) and its compute
budget. Every figure stands beside the paper's where the experiment names it (`paper` in the
preset), and a sentence says where our budget is far below the paper's. The PNG files go next to
the Markdown; the report is also stored in the database (the `reports` table), whose headline
table the dashboard shows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from league.evaluation.outcomes import point_ends_text
from league.store.db import read_session, with_retry, write_session
from league.store.models import Job, Population, Report, Run
from sim.errors import UserError
from sim.paths import writing

# The paper's budgets (docs/numbers.md), for the sentences that compare ours with them.
PAPER_EPISODES, PAPER_SEEDS = 500, 3
PAPER_BEST_RESPONSE_MAX_STEPS = 163_840_000
PAPER_REFINEMENT_STEPS = 4000 * 32_768
FAR_BELOW = 10.0  # "far below": the paper's budget is at least this many times ours
TRAIN_KINDS = ("train_flat", "train_high_level", "refine_skill")
# The report's summary tables, in order: where an experiment's rows go (its preset's `table`, and
# `tables` per opponent), each with its title and a sentence on what it holds
TABLES = {
    "headline": ("Headline", "As the paper measures: HCSP against the paper's one-exchange Bot, against Stage II "
                             "and against the flat baselines, each row with both sides' training budgets (like "
                             "with like where they are equal); Nash averaging over trained populations."),
    "beyond": ("Beyond the paper", "Against our full-rally `bot`, which plays every possession of a rally and is "
                                   "much stronger than the paper's Bot (the paper has no such row), and the Stage "
                                   "III policies that refine skills beyond Set."),
    "ablations": ("Ablations", "Each component against its ablation, at the budget each row's section states."),
    "other": ("Other comparisons", "Earlier or smaller measurements, kept for comparison (for example the "
                                   "baselines at a quarter of HCSP's budget)."),
}
DECISIVE_SENTENCE = ("Two win rates stand beside each other: draws as half, (W + D/2) / (W + D + L), the league's; and "
                     "decisive, W / (W + L) (0.5 with no decisive point), the paper's, so the paper's column compares "
                     "with the decisive one.")


@dataclass
class Section:
    title: str
    lines: list[str] = field(default_factory=list)


@dataclass
class Written:
    path: Path
    files: list[Path]
    headline: list[dict[str, str]]
    report_id: int | None  # its row in the database, when recorded


def write_report(engine: sa.Engine, runs: list[str], out: str | Path, record: bool = True) -> Written:
    """Writes the report to ``out`` (and its PNGs beside it); with ``record``, also keeps it in the
    database (the API's /reports/latest and the dashboard show the newest kept)."""
    out = Path(out)
    with writing(out, "report"):
        out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.stem
    files: list[Path] = []
    headline: list[dict[str, str]] = []
    sections: list[Section] = []
    budgets: list[str] = []
    exploited: list[dict[str, Any]] = []
    with read_session(engine) as s:
        found = {r.name: r for r in s.scalars(sa.select(Run).where(Run.name.in_(runs)))}
        if missing := [r for r in runs if r not in found]:
            known = ", ".join(s.scalars(sa.select(Run.name).order_by(Run.id))) or "none"
            raise UserError(f"no run named {', '.join(map(repr, missing))} in this database (runs: {known})")
        for name in runs:
            run = found[name]
            if "experiment" in run.config:
                sections.append(_experiment_section(engine, run, out, stem, files, headline, budgets))
            elif "exploitability" in run.config:
                exploited.append(_exploitability_section(s, run, sections))
            else:
                sections.append(_league_section(engine, s, run, out, stem, files, budgets))
    headline = _named_by_run(headline)
    text = _markdown(runs, headline, sections, budgets, [r for r in exploited if r])
    with writing(out, "report"):
        out.write_text(text)
    if not record:
        return Written(out, files, headline, None)

    def attempt() -> int:
        with write_session(engine) as s:
            report = Report(runs=list(runs), path=str(out), headline=headline, markdown=text)
            s.add(report)
            s.flush()
            return report.id

    return Written(out, files, headline, with_retry(attempt))


def _named_by_run(headline: list[dict[str, str]]) -> list[dict[str, str]]:
    """The summary rows, each naming the experiment or run it comes from."""
    return [{**{k: v for k, v in row.items() if k != "run"}, "what": f"{row['what']} ({row['run']})"}
            for row in headline]


def _markdown(runs: list[str], headline: list[dict[str, str]], sections: list[Section], budgets: list[str],
              exploited: list[dict[str, Any]] | None = None) -> str:
    lines = ["# Results", "",
             f"Written by `hcsp report {' '.join(runs)} --out ...` from the league database "
             f"({datetime.now().date().isoformat()}); every figure is one the league recorded on this "
             "machine, and the command writes this file again from the database.", ""]
    if headline:
        lines += [DECISIVE_SENTENCE, ""]
    for table, (title, sentence) in TABLES.items():
        rows = [h for h in headline if h["table"] == table]
        if not rows:
            continue
        lines += [f"## {title}", "", sentence, "",
                  "| what | the opponent, exactly | budget: environment steps of training, ours / theirs | "
                  "ours, draws as half [95%] | ours, decisive [95%] | the paper | what we conclude |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {h['what']} | {h['opponent']} | {h['budget']} | {h['ours']} | {h['decisive']} | {h['paper']} | "
                  f"{h['conclusion']} |" for h in rows]
        lines.append("")
    if exploited:
        from league.studies.exploitability_report import summary_table

        lines += ["## Exploitability", "", *summary_table(exploited), ""]
    for section in sections:
        lines += [f"## {section.title}", "", *section.lines, ""]
    if budgets:
        lines += ["## Budgets against the paper's", "", *[f"- {b}" for b in budgets], ""]
    return "\n".join(lines).rstrip() + "\n"


def _exploitability_section(s: Any, run: Run, sections: list[Section]) -> dict[str, Any] | None:
    """An exploitability evaluation's detail as a section; its summary for the table over targets."""
    from league.store.models import ExploitabilityEvaluation
    from league.studies.exploitability_report import section_lines

    evaluation = s.scalars(sa.select(ExploitabilityEvaluation).where(ExploitabilityEvaluation.run_id == run.id)).first()
    result = evaluation.results if evaluation is not None else None
    sections.append(Section(f"Exploitability: {run.name}",
                            section_lines(result) if result else ["Nothing finished yet."]))
    return result or None


def _pct(rate: float | None) -> str:
    return "-" if rate is None else f"{100 * rate:.1f}%"


def _interval(ci: list[float]) -> str:
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


# ------------------------------------------------------------------------------ experiments
def _experiment_section(engine: sa.Engine, run: Run, out: Path, stem: str, files: list[Path],
                        headline: list[dict[str, str]], budgets: list[str]) -> Section:
    from league.studies.experiment_summary import summary

    report = summary(engine, run.name)
    config = report["config"]
    paper: dict[str, str] = config.get("paper", {})
    budgets += [f"{run.name}: {note}" for note in config.get("notes", [])]
    if report["kind"] == "over_runs":
        return _over_runs(report, headline)
    episodes, seeds = config["episodes"], config["seeds"]
    section = Section(f"{'Head-to-head' if report['kind'] == 'head_to_head' else 'Nash averaging'}: {run.name}")
    if not report["complete"]:
        section.lines.append(f"Incomplete: {sum(m['seeds'] for m in report['matchups'])} of "
                             f"{len(report['matchups']) * seeds} matchup seeds are recorded.")
    section.lines.append(f"{episodes} episodes x {seeds} seeds per matchup (`hcsp eval experiment`, run "
                         f"{run.name!r}).")
    if episodes * seeds < PAPER_EPISODES * PAPER_SEEDS:
        budgets.append(f"{run.name}: {episodes} episodes x {seeds} seeds per matchup, where the paper plays "
                       f"{PAPER_EPISODES} x {PAPER_SEEDS}.")
    section.lines.append("")
    if report["kind"] == "head_to_head":
        _head_to_head(report, paper, section, headline)
        if config.get("table") == "ablations":
            _sides_curves(engine, report, out, stem, files, section)
    else:
        _nash(report, paper, out, stem, files, section, headline)
    section.lines += ["", "| side | what | members | budget: all its training (environment steps) | "
                      "its members' own training | their wall time |", "|---|---|---|---|---|---|"]
    shown = _shown(config)
    section.lines += [f"| {shown(x['label'])} | `{x['side']}` | {x['members']} | {x['training_steps']:,} | "
                      f"{x['env_steps']:,} | {x['wall_time_s']:.0f} s |" for x in report["sides"]]
    section.lines.append("\n(The budget is all the training behind a side, as its population file states it: a "
                         "Stage III policy's counts the Stage II population it refined and the refinements. A "
                         "member's own training leaves those out, and a warm-started snapshot's the snapshots "
                         "before it; a built-in has none.)")
    steps = sum(m["env_steps"] for m in report["matchups"])
    wall = sum(m["wall_s"] for m in report["matchups"])
    threads = int(config["threads"])
    reused = sum(m.get("reused", 0) for m in report["matchups"])
    taken = (f" A further {reused} matchup seeds were taken from {', '.join(config.get('reuse', []))}, which played "
             "them the same way, not played again." if reused else "")
    section.lines += ["", f"Evaluation compute: {steps:,} environment steps in {wall / 60:.1f} minutes on {threads} "
                          f"MuJoCo thread{'s' if threads > 1 else ''} ({wall * threads / 3600:.2f} CPU hours).{taken}"]
    return section


def _row(report: dict[str, Any], label: str, what: str, ours: str, opponent: str, decisive: str = "-",
         budget: str = "-") -> dict[str, str]:
    """A summary row of an experiment: `label` (an opponent, group, independent runs' key or
    "average") picks its table (`table`, `tables`), the paper's figure and its conclusion."""
    config = report["config"]
    return {"what": what, "ours": ours, "decisive": decisive, "paper": (config.get("paper") or {}).get(label, "-"),
            "run": report["name"], "opponent": opponent, "budget": budget,
            "table": (config.get("tables") or {}).get(label) or config.get("table") or "headline",
            "conclusion": (config.get("conclusions") or {}).get(label, "")}


def _sides_curves(engine: sa.Engine, report: dict[str, Any], out: Path, stem: str, files: list[Path],
                  section: Section) -> None:
    """An ablation's sides' learning curves on one plot (`sides_series`)."""
    series = sides_series(engine, report["sides"])
    if not series:
        return
    png = out.parent / f"{stem}-{report['name']}-curves.png"
    png.write_bytes(_curves_png(f"{report['name']}: the sides' learning curves", series))
    files.append(png)
    section.lines += ["", f"![{report['name']} learning curves]({png.name})", "",
                      "The sides' learning curves: each training that made a side, its win rate against the "
                      "mixture it trained against, per update."]


def sides_series(engine: sa.Engine, sides: list[dict[str, Any]]) -> dict[str, list[tuple[float, float]]]:
    """Each finished training of the runs that made each side (its ``source_runs``), by the side's
    label and the job. A training is drawn once, under the first side whose runs hold it (the
    subject first): a Stage III run's export of its Stage II names that run too, though those
    members were trained before it."""
    series: dict[str, list[tuple[float, float]]] = {}
    drawn: set[int] = set()
    with read_session(engine) as s:
        for side in sides:
            runs = list(s.scalars(sa.select(Run).where(Run.name.in_(side.get("source_runs", [])))))
            for job in s.scalars(sa.select(Job).where(Job.run_id.in_([r.id for r in runs]), Job.state == "done",
                                                      Job.kind.in_(TRAIN_KINDS)).order_by(Job.id)):
                if job.id not in drawn and (points := _curve_points(job)):
                    series[f"{side['label']}: {job.kind} (job {job.id})"] = points
                    drawn.add(job.id)
    return series


def _shown(config: dict[str, Any]) -> Callable[[str], str]:
    """A side's name in the report: its label, or the experiment's `shown` name for it."""
    shown = config.get("shown") or {}
    return lambda label: shown.get(label, label)


def _head_to_head(report: dict[str, Any], paper: dict[str, str], section: Section,
                  headline: list[dict[str, str]]) -> None:
    config = report["config"]
    label, name = config["subject_label"], _shown(config)
    subject = name(label)
    sides = {x["label"]: x for x in report["sides"]}

    def steps(label: str) -> str:
        return f"{sides[label]['training_steps']:,}" if label in sides else "-"

    section.lines += [f"| {subject} against | wins / draws / losses | draws as half [95%] | decisive [95%] | "
                      "over seeds (draws as half) | the paper |", "|---|---|---|---|---|---|"]
    for m in report["matchups"]:
        section.lines.append(f"| {name(m['b'])} | {m['wins']} / {m['draws']} / {m['losses']} | {_pct(m['win_rate'])} "
                             f"{_interval(m['ci95'])} | {_pct(m['decisive_rate'])} {_interval(m['decisive_ci95'])} | "
                             f"{_pct(m['win_rate_mean'])} +- {100 * m['win_rate_std']:.1f} | "
                             f"{paper.get(m['b'], '-')} |")
        opponent = sides[m["b"]]["side"] if m["b"] in sides else m["b"]
        headline.append(_row(report, m["b"], f"{subject} against {name(m['b'])}", f"{_pct(m['win_rate'])} "
                             f"{_interval(m['ci95'])}", f"`{opponent}`",
                             f"{_pct(m['decisive_rate'])} {_interval(m['decisive_ci95'])}",
                             f"{steps(label)} / {steps(m['b'])}"))
    averaged = config.get("average_of") or [m["b"] for m in report["matchups"]]
    played = [m for m in report["matchups"] if m["win_rate"] is not None and m["b"] in averaged]
    if len(played) > 1 and "average" in paper:  # an average over opponents the paper averages too
        average = sum(m["win_rate"] for m in played) / len(played)
        decisive = sum(m["decisive_rate"] for m in played) / len(played)
        section.lines.append(f"| average of {len(played)} | | {_pct(average)} | {_pct(decisive)} | | "
                             f"{paper.get('average', '-')} |")
        headline.append(_row(report, "average", f"{subject}'s average against {len(played)} opponents",
                             _pct(average), ", ".join(name(m["b"]) for m in played), _pct(decisive)))
    section.lines += ["", f"How points ended ({subject} or its opponent lost them so; draws by name):", "",
                      "| against | points ended |", "|---|---|"]
    section.lines += [f"| {name(m['b'])} | {point_ends_text(m['point_ends'], subject, name(m['b']))} |"
                      for m in report["matchups"]]
    rally = [(name(m["b"]), m["rally"]) for m in report["matchups"] if m["rally"]]
    if rally:
        section.lines += ["", "| against | hits per point | net crossings per point | points lost by a drone fault |",
                          "|---|---|---|---|"]
        section.lines += [f"| {b} | {r.get('hits_per_point', 0):.2f} | {r.get('net_crossings_per_point', 0):.2f} | "
                          f"{_pct(r.get('drone_fault_share'))} |" for b, r in rally]


def _over_runs(report: dict[str, Any], headline: list[dict[str, str]]) -> Section:
    """Independent runs' head-to-heads taken together: each run's row and the mean +- spread."""
    config, r = report["config"], report["over_runs"]
    subject, opponent = config["subject_label"], r["opponent"]
    section = Section(f"Over independent runs: {report['name']}")
    if not report["complete"]:
        section.lines += [f"Incomplete: {r['runs']} of the {len(config['of'])} experiments it names have figures "
                          "in this database.", ""]
    section.lines += [f"The same comparison made by {len(config['of'])} independent runs: each run's {subject} against "
                      f"its own {opponent}, as its experiment played it; then the mean and spread (the standard "
                      "deviation) over the runs.", "",
                      "| experiment | matchup | episodes | wins / draws / losses | draws as half [95%] | "
                      "decisive [95%] | budget: environment steps of training, ours / theirs |",
                      "|---|---|---|---|---|---|---|"]
    for p in r["parts"]:
        if "problem" in p:
            section.lines.append(f"| {p['experiment']} | {p['problem']} | | | | | |")
            continue
        section.lines.append(
            f"| {p['experiment']} | {p['a']} against {p['b']} | {p['episodes']:,} ({p['seeds']} seeds) | {p['wins']} / "
            f"{p['draws']} / {p['losses']} | {_pct(p['win_rate'])} {_interval(p['ci95'])} | "
            f"{_pct(p['decisive_rate'])} {_interval(p['decisive_ci95'])} | {p['sides']['a']['training_steps']:,} / "
            f"{p['sides']['b']['training_steps']:,} |")
    if not r["runs"]:
        return section
    ours = f"{_pct(r['mean'])} +- {100 * r['spread']:.1f}"
    decisive = f"{_pct(r['decisive_mean'])} +- {100 * r['decisive_spread']:.1f}"
    section.lines.append(f"| mean +- spread over {r['runs']} runs | | | | {ours} | {decisive} | |")
    opponents = ", ".join(f"`{p['sides']['b']['side']}`" for p in r["parts"] if "problem" not in p)
    headline.append(_row(report, opponent, f"{subject} against its own {opponent}, over {r['runs']} independent runs",
                         ours, f"each run's own: {opponents}", decisive,
                         f"{_steps_over(r['parts'], 'a')} / {_steps_over(r['parts'], 'b')}"))
    return section


def _steps_over(parts: list[dict[str, Any]], side: str) -> str:
    """The training budget of one side over several runs: one figure, or their range."""
    steps = sorted({p["sides"][side]["training_steps"] for p in parts if "problem" not in p})
    return "-" if not steps else f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}-{steps[-1]:,}"


def _nash(report: dict[str, Any], paper: dict[str, str], out: Path, stem: str, files: list[Path],
          section: Section, headline: list[dict[str, str]]) -> None:
    from league.meta.heatmap import render_heatmap

    nash = report.get("nash")
    if nash is None:
        section.lines.append("No evaluation yet: not every pair has been played.")
        return
    png = out.parent / f"{stem}-{report['name']}-heatmap.png"
    png.write_bytes(render_heatmap(np.asarray(nash["win_rates"]), nash["labels"],
                                   f"{report['name']}: row policy's win rate"))
    files.append(png)
    section.lines += [f"![{report['name']} heatmap]({png.name})", "",
                      "| policy | max-entropy Nash weight | win rate against the mixture |", "|---|---|---|"]
    section.lines += [f"| {label} | {weight:.3f} | {_pct(rate)} |"
                      for label, weight, rate in zip(nash["labels"], nash["weights"], nash["against_mixture"],
                                                     strict=True)]
    section.lines += ["", "| population | members | win rate against the mixture (+- over members) | the paper |",
                      "|---|---|---|---|"]
    runs = nash.get("runs", {})
    mixture = f"the max-entropy Nash mixture over {', '.join(nash['labels'])}"
    for group, r in nash["groups"].items():
        ours = f"{_pct(r['win_rate'])} +- {100 * r['spread']:.1f}"
        section.lines.append(f"| {group} | {', '.join(r['member_labels'])} | {ours} | {paper.get(group, '-')} |")
        if group in paper and group not in runs:
            headline.append(_row(report, group, f"{group} against the Nash mixture of {len(nash['labels'])}", ours,
                                 mixture))
    if not runs:
        return
    section.lines += ["", "| independent runs | each run against the mixture | mean +- spread over the runs | "
                      "the paper |", "|---|---|---|---|"]
    for name, r in runs.items():
        each = ", ".join(f"{label} {_pct(rate)}" for label, rate in zip(r["runs"], r["win_rates"], strict=True))
        ours = f"{_pct(r['mean'])} +- {100 * r['spread']:.1f}"
        section.lines.append(f"| {name} ({len(r['runs'])} runs) | {each} | {ours} | {paper.get(name, '-')} |")
        headline.append(_row(report, name, f"{name} against the Nash mixture of {len(nash['labels'])}, over "
                                           f"{len(r['runs'])} runs", ours, mixture))


# ------------------------------------------------------------------------------ league runs
def _league_section(engine: sa.Engine, s: Any, run: Run, out: Path, stem: str, files: list[Path],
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
            f"{m['losses']}, {_pct(m['win_rate'])} {_interval(m['ci95'])} draws as half, "
            f"{_pct(m['decisive_rate'])} {_interval(m['decisive_ci95'])} decisive.")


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
                f"{_pct(r.get('best_win_rate'))} | {'yes' if r.get('kept') else 'no'} | "
                f"{_pct(f.get('shipped'))} / {_pct(f.get('refined'))} | "
                + (f"{_pct(court.get('shipped'))} / {_pct(court.get('refined'))}" if court else "-") + " |")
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
    points = ", ".join(f"update {c['update']}: {_pct(c['win_rate'])}" for c in r.get("checkpoints", []))
    kept_before = sum(1 for o in r.get("opponents", []) if o.get("skills"))
    against = (f"the league (Stage II and {kept_before} kept candidate{'s' if kept_before > 1 else ''})"
               if kept_before else "Stage II")
    updates = f" in {r['updates']} updates" if r.get("updates") else ""
    early = ", stopped early: its training win rate had flattened" if r.get("stopped_early") else ""
    text = (f"Stage III refinement of {', '.join(r.get('skills', []))} (job {job.id}, "
            f"{int(r.get('env_steps', 0)):,} environment steps{updates}{early}): its checkpoints against {against} "
            f"{points}; the best {_pct(r.get('best_win_rate'))}, "
            f"{'kept' if r.get('kept') else 'not kept'} (threshold {_pct(r.get('threshold'))}).")
    stage1 = r.get("stage1") or {}
    if stage1:
        text += " On its Stage I task (success rate): " + "; ".join(
            f"{skill} shipped {_pct(f['shipped'])}, refined {_pct(f['refined'])} ({f['episodes']} episodes)"
            + (f", its legal hits landing in the other court shipped {_pct(f['in_court']['shipped'])}, "
               f"refined {_pct(f['in_court']['refined'])}" if f.get("in_court") else "")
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
              f"(job {job.id})": points for job in train_jobs if (points := _curve_points(job))}
    return _curves_png(f"{name}: learning curves", series) if series else None


def run_learning_curves_png(engine: sa.Engine, run_name: str) -> bytes | None:
    """`learning_curves_png` of the named run's finished training jobs, read from the database."""
    with read_session(engine) as s:
        run = s.scalars(sa.select(Run).where(Run.name == run_name)).first()
        if run is None:
            return None
        jobs = list(s.scalars(sa.select(Job).where(Job.run_id == run.id, Job.kind.in_(TRAIN_KINDS),
                                                   Job.state == "done").order_by(Job.id)))
        return learning_curves_png(run.name, jobs)


def _curve_points(job: Job) -> list[tuple[float, float]]:
    """A training job's learning curve, (environment steps, win rate) per update with a win rate."""
    return [(c[0], c[1]) for c in (job.result or {}).get("curve") or [] if c[1] is not None]


def _curves_png(title: str, series: dict[str, list[tuple[float, float]]]) -> bytes:
    from league.meta.heatmap import render_curves

    return render_curves(series, title, "environment steps of its training", "win rate against the mixture")


def latest_report(engine: sa.Engine) -> Report | None:
    with read_session(engine) as s:
        report = s.scalars(sa.select(Report).order_by(Report.id.desc()).limit(1)).first()
        if report is not None:
            s.expunge(report)
        return report

