"""`hcsp league run CONFIG` (a league on local Ray or a cluster) and `hcsp eval matchup A B`.

Both show progress in a terminal (one line redrawn in place) and write the same as JSON lines
on stderr when not attached to one.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sim import cli_args
from sim.errors import UserError
from workers.sides import SIDE_HELP

AddCommand = Callable[[str | None, str, str], argparse.ArgumentParser]
PROGRESS_EVERY_S = 2.0  # structured progress lines when not a terminal


def run_name(text: str) -> str:
    """A run's name as a command's argument (argparse ``type=``): ``league.running.config.run_name``, the
    one rule, imported only when a name is given (the config's imports are slow for `hcsp --help`)."""
    from league.running.config import run_name as rule

    return rule(text)


def register(add: AddCommand) -> None:
    run = add("league", "run", "start or resume the league run a TOML config names (local Ray, or a cluster)")
    run.add_argument("config", help="TOML file (see presets/smoke.toml)")
    run.add_argument("--db", help="database URL (default: $HCSP_DATABASE_URL, else runs/league.db); on a cluster "
                                  "it must be reachable from the head node")
    run.add_argument("--address", help="Ray address (auto: the cluster this machine belongs to); default: "
                                       "$RAY_ADDRESS inside `ray job submit`, else a local Ray on 127.0.0.1")
    run.add_argument("--cpus", type=cli_args.cpus, help="CPUs of a local Ray (default: the machine's)")
    run.add_argument("--artifacts", metavar="DIR",
                     help="the run's output folder: checkpoints, MCAP replays and TensorBoard logs (default: the "
                          "config's run.artifacts, else runs/NAME/artifacts); shared storage on a multi-node cluster")
    run.set_defaults(func=run_command)

    matchup = add("eval", "matchup", "head-to-head: wins, draws, losses with 95% intervals per seed and averaged")
    matchup.add_argument("a", help=SIDE_HELP)
    matchup.add_argument("b", help=SIDE_HELP)
    matchup.add_argument("--episodes", type=cli_args.count, default=500, help="episodes per seed (default 500)")
    matchup.add_argument("--seeds", type=cli_args.count, default=3, help="seeds (default 3)")
    matchup.add_argument("--seed", type=cli_args.seed, default=0, help="first seed (default 0)")
    matchup.add_argument("--games", type=cli_args.worlds, default=32, help="games stepped together (default 32)")
    matchup.add_argument("--db", help="database URL for policy ids and population names")
    matchup.add_argument("--replays", metavar="DIR", help="write an MCAP replay of every point played into DIR")
    matchup.add_argument("--threads", type=cli_args.threads, default=1, help="MuJoCo threads (default 1)")
    matchup.add_argument("--json", action="store_true",
                         help="print one JSON object (with `rally`: hits and net crossings per point, the "
                              "share of points lost by a drone fault, the share with an attack over the net by both "
                              "teams)")
    matchup.set_defaults(func=matchup_command)


class Progress:
    """A redrawn line on a terminal; JSON lines (at most every PROGRESS_EVERY_S) otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.last = 0.0
        self.last_stage: str | None = None

    def show(self, report: dict[str, Any], text: str, force: bool = False) -> None:
        if self.tty:
            print(f"\r\033[K{text}", end="", file=sys.stderr, flush=True)
            return
        changed = report.get("stage") != self.last_stage
        if force or changed or time.monotonic() - self.last >= PROGRESS_EVERY_S:
            print(json.dumps({"progress": report}), file=sys.stderr, flush=True)
            self.last, self.last_stage = time.monotonic(), report.get("stage")

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def _line(p: dict[str, Any]) -> str:
    j = p["jobs"]
    eta = "?" if p["eta_s"] is None else f"{p['eta_s']:.0f}s"
    return (f"{p['run']}: {p['stage']:<12} members {p['members']}/{p['population_size']}  jobs queued {j['queued']} "
            f"running {j['running']} done {j['done']} failed {j['failed']}  {p['episodes_per_s']:.1f} episodes/s  "
            f"{p['env_steps_per_s']:.0f} steps/s  ETA {eta}{_training(p.get('training'))}")


def _training(t: dict[str, Any] | None) -> str:
    if not t or t.get("win_rate") is None:
        return ""
    return f"  best response {t['generation']}: {t['updates']} updates, win rate {t['win_rate']:.3f} vs the mixture"


def run_command(args: argparse.Namespace) -> int:
    from league.running.config import load_config
    from league.store.db import checkpoint_wal, open_database
    from league.store.errors import DatabaseUnavailable
    from workers.raylocal import connect

    config = load_config(args.config)  # a bad config or database URL is an error before Ray starts
    config.run.artifacts = str(Path(args.artifacts or config.artifact_dir()).resolve())
    if config.population.start_from:  # actors may run elsewhere: the file by its absolute path, checked now
        from workers.population_file import read_population_file

        config.population.start_from = str(Path(config.population.start_from).resolve())
        read_population_file(config.population.start_from)
    if config.finish.enabled and _complete(config, args):
        return 0
    open_database(args.db).dispose()  # created or upgraded now: a database that cannot be opened stops us before Ray
    where = connect(args.address, args.cpus)  # before anything imports ray (it reads its settings then)
    import ray

    from league.running.coordinator import absolute_url, coordinator_name, start

    url = absolute_url(args.db)

    progress = Progress()
    print(json.dumps({"run": config.run.name, "ray": where, "database": _shown(url)}), file=sys.stderr, flush=True)
    try:
        coordinator = start(config, url)
    except ValueError as exc:
        raise UserError(f"run {config.run.name!r} already has a Coordinator ({coordinator_name(config.run.name)}) "
                        f"on this cluster: {exc}") from None
    try:
        while True:
            report = ray.get(coordinator.step.remote())
            progress.show(report, _line(report), force=report["done"])
            if report["done"]:
                break
    except DatabaseUnavailable as exc:
        raise UserError(f"{exc}; nothing recorded is lost: `hcsp league run {args.config}` resumes the run") from None
    finally:
        progress.close()
        ray.kill(coordinator)
        checkpoint_wal(url)  # the Coordinator's connections died with it: the file alone holds the run
    if report["error"]:
        raise UserError(f"run {config.run.name!r} stopped: {report['error']}")
    print(json.dumps({k: report[k] for k in ("run", "run_id", "stage", "members", "jobs", "episodes", "env_steps",
                                             "elapsed_s")}))
    if config.finish.enabled:
        from league.studies.finish import finish_run, print_summary

        print(json.dumps({"finish": "exporting, drawing heatmaps, playing Stage III against Stage II"}),
              file=sys.stderr, flush=True)
        print_summary(finish_run(config, url, args.db, args.config), wall_s=report["elapsed_s"])
    return 0


def _complete(config, args: argparse.Namespace) -> bool:
    """A finished run with a summary: print it again, and how to start afresh."""
    from league.store.db import database_url
    from league.studies.finish import completed_summary, print_summary

    summary = completed_summary(config, database_url(args.db))
    if summary is None:
        return False
    print_summary(summary)
    print(f"\nrun {config.run.name!r} is complete. To start a fresh one, remove its database and artifacts "
          f"({summary['database']}, {summary['artifacts']}), or run the config with another --db and --artifacts.")
    return True


def _shown(url: str) -> str:
    import sqlalchemy as sa

    return sa.engine.make_url(url).render_as_string(hide_password=True)


def matchup_command(args: argparse.Namespace) -> int:
    from league.evaluation.outcomes import point_ends_text, serve_receive_text
    from league.running.matchup import play_matchup, resolve
    from league.store.db import READ_HINT, open_database
    from sim.paths import output_folder

    if args.replays:
        output_folder(args.replays, "--replays")

    engines = []

    def engine():  # the database only names the sides: opened read-only, the file left as it is
        if not engines:
            engines.append(open_database(args.db, read_only=True, create_hint=READ_HINT))
        return engines[0]

    a, b = resolve(args.a, engine), resolve(args.b, engine)
    for opened in engines:
        opened.dispose()
    progress = Progress()

    def on_seed(row: dict[str, Any]) -> None:
        r = row["a"]
        progress.show({"stage": f"seed {row['seed']}", **row},
                      f"seed {row['seed']}: A {r['wins']}/{r['draws']}/{r['losses']} (w/d/l), "
                      f"{_rates(r)}", force=True)

    try:
        report = play_matchup(a, b, args.episodes, args.seeds, args.seed, args.games, on_seed,
                              replays=args.replays, nthread=args.threads)
    finally:
        progress.close()
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"A: {report['a']}\nB: {report['b']}\n{args.episodes} episodes per seed, {args.seeds} seeds")
    for row in report["seeds"]:
        print(f"  seed {row['seed']}:  A {_counts(row['a'])}   B {_counts(row['b'])}")
    avg = report["average"]
    print(f"  all:     A {_counts(avg['a'])}   B {_counts(avg['b'])}")
    print(f"  A's win rate over seeds {avg['a_win_rate_mean']:.3f} ± {avg['a_win_rate_std']:.3f} (draws as half), "
          f"{avg['a_decisive_rate_mean']:.3f} ± {avg['a_decisive_rate_std']:.3f} (decisive: W / (W + L))")
    r = report["rally"]
    print(f"rallies: {r['hits_per_point']:.2f} hits and {r['net_crossings_per_point']:.2f} net crossings per point, "
          f"{r['drone_fault_share']:.3f} of points lost by a drone fault, {r['second_attack_share']:.3f} with an "
          f"attack over the net by both teams")
    if serve_receive_text(r):
        print(f"serves: {serve_receive_text(r)}")
    if args.replays:
        print(f"replays: {report['replays']['files']} MCAP files in {args.replays}")
    print(f"how points ended (A or B lost them so): {point_ends_text(report['point_ends'], 'A', 'B')}")
    return 0


def _rates(side: dict[str, Any]) -> str:
    return (f"win rate {side['win_rate']:.3f} [{side['ci95'][0]:.3f}, {side['ci95'][1]:.3f}] draws as half, "
            f"{side['decisive_rate']:.3f} [{side['decisive_ci95'][0]:.3f}, {side['decisive_ci95'][1]:.3f}] decisive")


def _counts(side: dict[str, Any]) -> str:
    return f"{side['wins']}/{side['draws']}/{side['losses']} w/d/l, {_rates(side)}"
