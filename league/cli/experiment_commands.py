"""`hcsp eval experiment PRESET` and `hcsp eval nash-averaging --policies ...` (league.studies.experiments)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from league.cli.run_commands import Progress, run_name
from sim import cli_args
from sim.errors import UserError
from workers.sides import BUILT_IN_HELP

DB_HELP = "database URL (default: $HCSP_DATABASE_URL, else runs/league.db)"


def register(add) -> None:
    reproduce = add(None, "reproduce",
                    "the paper's tables from nothing: print the plan (each run, its steps and estimated CPU hours), "
                    "then run what the database does not hold yet, and write the report; resumes after a kill")
    reproduce.add_argument("--plan", default="presets/reproduce.toml",
                           help="plan TOML (default presets/reproduce.toml)")
    reproduce.add_argument("--stage1", action="store_true",
                           help="also train the skills (Stage I) into runs/skills/; default: the shipped skills")
    reproduce.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    reproduce.set_defaults(func=reproduce_command)

    experiment = add("eval", "experiment",
                     "run an experiment preset (presets/experiments/): head-to-head matchups or a Nash averaging, "
                     "kept in the database and resumed where it stopped")
    experiment.add_argument("preset", help="TOML file (see presets/experiments/)")
    experiment.add_argument("--db", help=DB_HELP)
    experiment.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    experiment.set_defaults(func=experiment_command)

    nash = add("eval", "nash-averaging",
               "play every pair of a policy set, solve the max-entropy Nash mixture and score each policy and "
               "population against it; stored in the database (the API's /nash-evaluations)")
    nash.add_argument("--policies", nargs="+", required=True, metavar="[LABEL=]POLICY",
                      help="two or more: a population.json (its member of the largest weight), FILE#NAME (that "
                           "member), a checkpoint path, or " + BUILT_IN_HELP + "; LABEL= names it in the tables")
    nash.add_argument("--episodes", type=cli_args.count, default=500, help="episodes per pair and seed (default 500)")
    nash.add_argument("--seeds", type=cli_args.count, default=3, help="seeds (default 3)")
    nash.add_argument("--seed", type=cli_args.seed, default=0, help="first seed (default 0)")
    nash.add_argument("--games", type=cli_args.worlds, default=64, help="games stepped together (default 64)")
    nash.add_argument("--threads", type=cli_args.threads, default=1, help="MuJoCo threads (default 1)")
    nash.add_argument("--name", type=run_name, default="nash-averaging",
                      help="the experiment's run name (default nash-averaging)")
    nash.add_argument("--db", help=DB_HELP)
    nash.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    nash.set_defaults(func=nash_command)

    report = add(None, "report", "write the results report (Markdown, heatmap and learning-curve PNGs next to it) "
                                 "from the runs and experiments the database holds")
    report.add_argument("runs", nargs="+", metavar="RUN", type=run_name,
                        help="run names: experiments and league runs, in the order their sections appear")
    report.add_argument("--out", required=True, help="the Markdown file to write (e.g. docs/results.md)")
    report.add_argument("--db", help=DB_HELP)
    report.add_argument("--record", action="store_true",
                        help="also keep the report in the database, where the API and the dashboard show the newest "
                             "(without it the database is opened read-only and left as it is)")
    report.set_defaults(func=report_command)


def experiment_command(args: argparse.Namespace) -> int:
    from league.studies.experiment_config import load_experiment

    return _run(load_experiment(args.preset), args)


def nash_command(args: argparse.Namespace) -> int:
    from league.studies.experiment_config import parse_experiment

    policies: dict[str, str] = {}
    for item in args.policies:
        label, _, ref = item.rpartition("=") if "=" in item else ("", "", item)
        label = label or _default_label(ref, policies)
        if label in policies:
            raise UserError(f"--policies: the label {label!r} is given twice; name them with LABEL=POLICY")
        policies[label] = ref
    config = parse_experiment({"name": args.name, "kind": "nash_averaging", "episodes": args.episodes,
                               "seeds": args.seeds, "seed": args.seed, "games": args.games,
                               "threads": args.threads, "policies": policies}, "--policies")
    return _run(config, args)


def _default_label(ref: str, taken: dict[str, str]) -> str:
    from pathlib import Path

    path, _, member = ref.partition("#")
    base = member or (Path(path).parent.name if path.endswith(".json") else Path(path).stem) or ref
    label, k = base, 2
    while label in taken:
        label, k = f"{base}-{k}", k + 1
    return label


def _run(config, args: argparse.Namespace) -> int:
    from league.store.db import open_database
    from league.studies.experiments import run_experiment

    engine = open_database(args.db)
    progress = Progress()

    def on_result(r: dict[str, Any]) -> None:
        taken = r.get("reused_from", {}).get("experiment")
        progress.show({"stage": "experiment", **{k: r[k] for k in ("a", "b", "seed", "wins", "draws", "losses",
                                                                  "done", "of")},
                       **({"taken_from": taken} if taken else {})},
                      f"{config.name}: {r['done']}/{r['of']}  {r['a']} vs {r['b']} seed {r['seed']}: "
                      f"{r['wins']}/{r['draws']}/{r['losses']} (w/d/l), win rate {r['win_rate']:.3f}"
                      + (f" (taken from {taken})" if taken else ""), force=True)

    try:
        report = run_experiment(config, engine, on_result)
    finally:
        progress.close()
        engine.dispose()
    if args.json:
        print(json.dumps(report))
    else:
        print_summary(report)
    return 0


def print_summary(report: dict[str, Any]) -> None:
    from league.evaluation.outcomes import point_ends_text

    c = report["config"]
    if report["kind"] == "over_runs":
        r = report["over_runs"]
        print(f"experiment {report['name']!r} (over_runs): {c['subject_label']} against its own {r['opponent']} "
              f"in {len(r['parts'])} independent runs")
        for p in r["parts"]:
            print(f"  {p['experiment']}: " + (p["problem"] if "problem" in p else
                  f"{p['wins']}/{p['draws']}/{p['losses']} w/d/l  win rate {p['win_rate']:.3f} "
                  f"[{p['ci95'][0]:.3f}, {p['ci95'][1]:.3f}] draws as half, {p['decisive_rate']:.3f} decisive"))
        if r["runs"]:
            print(f"  over {r['runs']} runs: {r['mean']:.3f} ± {r['spread']:.3f} draws as half, "
                  f"{r['decisive_mean']:.3f} ± {r['decisive_spread']:.3f} decisive")
        return
    print(f"experiment {report['name']!r} ({report['kind']}): {c['episodes']} episodes x {c['seeds']} seeds "
          f"per matchup")
    if report["kind"] == "head_to_head":
        width = max(len(m["b"]) for m in report["matchups"])
        for m in report["matchups"]:
            print(f"  {m['a']} vs {m['b']:<{width}}  {m['wins']}/{m['draws']}/{m['losses']} w/d/l  win rate "
                  f"{m['win_rate']:.3f} [{m['ci95'][0]:.3f}, {m['ci95'][1]:.3f}] draws as half, "
                  f"{m['decisive_rate']:.3f} [{m['decisive_ci95'][0]:.3f}, {m['decisive_ci95'][1]:.3f}] decisive; "
                  f"over seeds {m['win_rate_mean']:.3f} ± {m['win_rate_std']:.3f}")
            ends = point_ends_text(m["point_ends"], m["a"], m["b"])
            print(f"  {'':<{len(m['a']) + width + 4}}  points ended: {ends}")
        rates = [m["win_rate"] for m in report["matchups"]]
        decisive = [m["decisive_rate"] for m in report["matchups"]]
        print(f"  average over {len(rates)} opponents: {sum(rates) / len(rates):.3f} draws as half, "
              f"{sum(decisive) / len(decisive):.3f} decisive")
        return
    nash = report["nash"]
    width = max(len(x) for x in nash["labels"])
    print(f"Nash averaging (evaluation {nash['evaluation_id']}): max-entropy Nash weights and win rate against "
          "the mixture")
    for label, weight, rate in zip(nash["labels"], nash["weights"], nash["against_mixture"], strict=True):
        print(f"  {label:<{width}}  weight {weight:.3f}  against the mixture {rate:.3f}")
    for group, r in nash["groups"].items():
        print(f"  population {group}: {r['win_rate']:.3f} ± {r['spread']:.3f} against the mixture "
              f"({len(r['member_ids'])} members)")


def reproduce_command(args: argparse.Namespace) -> int:
    from league.studies.reproduce import load_plan, run_plan

    return run_plan(load_plan(args.plan), stage1=args.stage1, dry_run=args.dry_run)


def report_command(args: argparse.Namespace) -> int:
    from league.store.db import READ_HINT, open_database
    from league.studies.report import write_report
    from sim.paths import output_file

    output_file(args.out, "--out")
    engine = (open_database(args.db, create=False) if args.record
              else open_database(args.db, read_only=True, create_hint=READ_HINT))
    try:
        written = write_report(engine, args.runs, args.out, record=args.record)
    finally:
        engine.dispose()
    kept = f" (report {written.report_id} in the database)" if written.report_id is not None else ""
    print(f"wrote {written.path}{kept} and {len(written.files)} PNG files")
    for row in written.headline:
        print(f"  {row['what']}: {row['ours']} (the paper: {row['paper']})")
    return 0
