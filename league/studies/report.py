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
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from league.evaluation.outcomes import point_ends_text
from league.store.db import read_session, with_retry, write_session
from league.store.models import Job, Report, Run
from league.studies.report_league import curve_points, curves_png, league_section
from league.studies.report_summary import summary_lines
from league.studies.sections import (
    PAPER_EPISODES,
    PAPER_SEEDS,
    TRAIN_KINDS,
    Section,
    interval,
    mean_spread,
    percent,
)
from sim.errors import UserError
from sim.paths import writing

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
                sections.append(league_section(engine, s, run, out, stem, files, budgets))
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
    lines += summary_lines(runs, headline, exploited)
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
    png.write_bytes(curves_png(f"{report['name']}: the sides' learning curves", series))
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
                if job.id not in drawn and (points := curve_points(job)):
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
        section.lines.append(f"| {name(m['b'])} | {m['wins']} / {m['draws']} / {m['losses']} | "
                             f"{percent(m['win_rate'])} {interval(m['ci95'])} | "
                             f"{percent(m['decisive_rate'])} {interval(m['decisive_ci95'])} | "
                             f"{mean_spread(m['win_rate_mean'], m['win_rate_std'])} | "
                             f"{paper.get(m['b'], '-')} |")
        opponent = sides[m["b"]]["side"] if m["b"] in sides else m["b"]
        headline.append(_row(report, m["b"], f"{subject} against {name(m['b'])}", f"{percent(m['win_rate'])} "
                             f"{interval(m['ci95'])}", f"`{opponent}`",
                             f"{percent(m['decisive_rate'])} {interval(m['decisive_ci95'])}",
                             f"{steps(label)} / {steps(m['b'])}"))
    averaged = config.get("average_of") or [m["b"] for m in report["matchups"]]
    played = [m for m in report["matchups"] if m["win_rate"] is not None and m["b"] in averaged]
    if len(played) > 1 and "average" in paper:  # an average over opponents the paper averages too
        average = sum(m["win_rate"] for m in played) / len(played)
        decisive = sum(m["decisive_rate"] for m in played) / len(played)
        section.lines.append(f"| average of {len(played)} | | {percent(average)} | {percent(decisive)} | | "
                             f"{paper.get('average', '-')} |")
        headline.append(_row(report, "average", f"{subject}'s average against {len(played)} opponents",
                             percent(average), ", ".join(name(m["b"]) for m in played), percent(decisive)))
    section.lines += ["", f"How points ended ({subject} or its opponent lost them so; draws by name):", "",
                      "| against | points ended |", "|---|---|"]
    section.lines += [f"| {name(m['b'])} | {point_ends_text(m['point_ends'], subject, name(m['b']))} |"
                      for m in report["matchups"]]
    rally = [(name(m["b"]), m["rally"]) for m in report["matchups"] if m["rally"]]
    if rally:
        section.lines += ["", "| against | hits per point | net crossings per point | points lost by a drone fault |",
                          "|---|---|---|---|"]
        section.lines += [f"| {b} | {r.get('hits_per_point', 0):.2f} | {r.get('net_crossings_per_point', 0):.2f} | "
                          f"{percent(r.get('drone_fault_share'))} |" for b, r in rally]


def _over_runs(report: dict[str, Any], headline: list[dict[str, str]]) -> Section:
    """Independent runs' head-to-heads taken together: each run's row and the mean ± spread."""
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
            f"{p['draws']} / {p['losses']} | {percent(p['win_rate'])} {interval(p['ci95'])} | "
            f"{percent(p['decisive_rate'])} {interval(p['decisive_ci95'])} | {p['sides']['a']['training_steps']:,} / "
            f"{p['sides']['b']['training_steps']:,} |")
    if not r["runs"]:
        return section
    ours = mean_spread(r["mean"], r["spread"])
    decisive = mean_spread(r["decisive_mean"], r["decisive_spread"])
    section.lines.append(f"| mean ± spread over {r['runs']} runs | | | | {ours} | {decisive} | |")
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
    section.lines += [f"| {label} | {weight:.3f} | {percent(rate)} |"
                      for label, weight, rate in zip(nash["labels"], nash["weights"], nash["against_mixture"],
                                                     strict=True)]
    section.lines += ["", "| population | members | win rate against the mixture (± over members) | the paper |",
                      "|---|---|---|---|"]
    runs = nash.get("runs", {})
    mixture = f"the max-entropy Nash mixture over {', '.join(nash['labels'])}"
    for group, r in nash["groups"].items():
        ours = mean_spread(r["win_rate"], r["spread"])
        section.lines.append(f"| {group} | {', '.join(r['member_labels'])} | {ours} | {paper.get(group, '-')} |")
        if group in paper and group not in runs:
            headline.append(_row(report, group, f"{group} against the Nash mixture of {len(nash['labels'])}", ours,
                                 mixture))
    if not runs:
        return
    section.lines += ["", "| independent runs | each run against the mixture | mean ± spread over the runs | "
                      "the paper |", "|---|---|---|---|"]
    for name, r in runs.items():
        each = ", ".join(f"{label} {percent(rate)}" for label, rate in zip(r["runs"], r["win_rates"], strict=True))
        ours = mean_spread(r["mean"], r["spread"])
        section.lines.append(f"| {name} ({len(r['runs'])} runs) | {each} | {ours} | {paper.get(name, '-')} |")
        headline.append(_row(report, name, f"{name} against the Nash mixture of {len(nash['labels'])}, over "
                                           f"{len(r['runs'])} runs", ours, mixture))


def latest_report(engine: sa.Engine) -> Report | None:
    with read_session(engine) as s:
        report = s.scalars(sa.select(Report).order_by(Report.id.desc()).limit(1)).first()
        if report is not None:
            s.expunge(report)
        return report

