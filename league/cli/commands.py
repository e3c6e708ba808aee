"""The league's commands: `hcsp league show`, `hcsp league solve`, `hcsp bench solvers`."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.orm import Session

from league.cli.run_commands import run_name
from sim import cli_args
from sim.errors import UserError
from workers.sides import SIDE_HELP

AddCommand = Callable[[str | None, str, str], argparse.ArgumentParser]


def register(add: AddCommand) -> None:
    show = add("league", "show", "populations, members, win-rate matrix and meta-strategy of a run")
    show.add_argument("--run", type=cli_args.database_id, help="run id (default: the newest run)")
    show.add_argument("--db", help="database URL (default: $HCSP_DATABASE_URL, else runs/league.db)")
    show.add_argument("--json", action="store_true", help="print one JSON object")
    show.set_defaults(func=show_command)

    export = add("league", "export", "write a population (population.json and its members' checkpoints) to a folder")
    export.add_argument("population", nargs="?", help="population name (newest run first, or the run --run "
                        "names), or a Stage III refinement's checkpoint folder (OUT/checkpoint-NNNNN), written as a "
                        "population of its one candidate")
    export.add_argument("--candidate", action="store_true", help="instead of a population: the candidate of the "
                        "last refinement the run (--run) kept, its best checkpoint, as a population of one")
    export.add_argument("--out", required=True, help="folder to write population.json and the checkpoints into")
    export.add_argument("--run", type=run_name, help="run name")
    export.add_argument("--db", help="database URL (default: $HCSP_DATABASE_URL, else runs/league.db)")
    export.set_defaults(func=export_command)

    relocate = add("league", "relocate", "point each policy whose checkpoint file is missing at a file with the same "
                                         "sha256 under the search folders (a moved or shipped database)")
    relocate.add_argument("--search", action="append", metavar="DIR",
                          help="a folder to look in, repeatable (default: checkpoints)")
    relocate.add_argument("--db", help="database URL (default: $HCSP_DATABASE_URL, else runs/league.db)")
    relocate.set_defaults(func=relocate_command)

    solve = add("league", "solve", "solve a meta-game: distribution, game value and exploitability")
    solve.add_argument("matrix", type=Path, help="JSON file: a list of rows (payoffs, or win rates)")
    solve.add_argument("--solver", default="maxent_nash", help="meta-solver name (default: maxent_nash)")
    solve.add_argument("--win-rates", action="store_true", help="the rows are win rates in [0, 1]")
    solve.add_argument("--json", action="store_true", help="print one JSON object")
    solve.set_defaults(func=solve_command)

    bench = add("bench", "solvers", "seconds per solve and exploitability of psro_nash and maxent_nash")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--sizes", type=cli_args.comma_separated(cli_args.bounded_int(1, 2000, "a matrix size")),
                       default=[10, 50, 100, 200, 500],
                       help="comma-separated matrix sizes (default 10,50,100,200,500)")
    bench.add_argument("--repeats", type=cli_args.count, default=5, help="random matrices per size (default 5)")
    bench.add_argument("--seed", type=cli_args.seed, default=0, help="seed of the random matrices (default 0)")
    bench.set_defaults(func=bench_command)

    from league.cli import experiment_commands, exploitability_commands, run_commands

    loops = add("bench", "exploiters", "each exploiter kind's training loop against the target, alone and one per "
                                       "core side by side (as an evaluation's seeds train), against its bound on "
                                       "this machine's cores")
    loops.add_argument("target", metavar="TARGET", nargs="?", default="checkpoints/league/hcsp/population.json",
                       help="what the exploiters train against (default: the headline, "
                            "checkpoints/league/hcsp/population.json); " + SIDE_HELP)
    loops.add_argument("--kinds", type=exploitability_commands.kinds, default=None,
                       help="comma-separated exploiter kinds: shipped, own, refine (default: all three)")
    loops.add_argument("--updates", type=cli_args.count, default=6, help="updates measured per loop (default 6)")
    loops.add_argument("--warmup", type=cli_args.count, default=2, help="updates first left out (default 2)")
    loops.add_argument("--games", type=cli_args.worlds, default=64, help="games stepped together (default 64)")
    loops.add_argument("--rollout-steps", type=cli_args.count, default=200,
                       help="control steps per update (default 200)")
    loops.add_argument("--processes", type=cli_args.cpus, default=None,
                       help="loops side by side (default: one per core)")
    loops.add_argument("--db", help="database URL, for a TARGET that names a policy or population by id")
    loops.add_argument("--json", action="store_true", help="print one JSON object")
    loops.set_defaults(func=bench_exploiters_command)

    run_commands.register(add)
    experiment_commands.register(add)
    exploitability_commands.register(add)


def solve_command(args: argparse.Namespace) -> int:
    from league.evaluation.matrix import check_win_rates, payoff_from_win_rates
    from league.meta.solvers import check_payoff, exploitability, game_value, get_solver

    solver = get_solver(args.solver)
    rows = _read_json(args.matrix)
    payoff = check_payoff(payoff_from_win_rates(check_win_rates(rows)) if args.win_rates else rows)
    dist = solver(payoff)
    report = {
        "solver": args.solver,
        "n": len(payoff),
        "distribution": dist.tolist(),
        "game_value": game_value(payoff),
        "exploitability": exploitability(payoff, dist),
    }
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"solver {args.solver}, {len(payoff)} policies")
    for k, weight in enumerate(dist):
        print(f"  {k:>4}  {weight:.6f}")
    print(f"game value {report['game_value']:.3g}, exploitability {report['exploitability']:.3g}")
    return 0



def show_command(args: argparse.Namespace) -> int:
    from league.store.db import READ_HINT, open_database, read_session

    engine = open_database(args.db, read_only=True, create_hint=READ_HINT)  # the file is left as it is
    with read_session(engine) as session:
        report = _league_state(session, args.run)
    engine.dispose()
    if args.json:
        print(json.dumps(report))
    else:
        _print_state(report)
    return 0


CURVES_FILE = "learning_curves.png"  # beside an exported population.json, when its run trained members


def export_command(args: argparse.Namespace) -> int:
    from league.running.matchup import export_candidate, is_candidate_folder
    from league.running.population_files import FILE, export_population, kept_candidate
    from league.store.db import READ_HINT, open_database
    from league.studies.report_league import run_learning_curves_png
    from sim.paths import output_folder

    output_folder(args.out, "--out", make=False)  # a bad one is named before the database is opened
    if args.candidate == (args.population is not None):
        raise UserError("hcsp league export takes a population (a name or a refinement's checkpoint folder) or "
                        "--candidate with --run, not both and not neither")
    if args.candidate:
        if not args.run:
            raise UserError("--candidate needs --run: the run whose last kept refinement's candidate to export")
        engine = open_database(args.db, read_only=True, create_hint=READ_HINT)
        try:
            folder, started_from = kept_candidate(engine, args.run)
        finally:
            engine.dispose()
        args.population = str(folder)
    else:
        started_from = None
    if is_candidate_folder(args.population):
        output_folder(args.out, "--out")
        document = export_candidate(args.population, args.out, started_from)
        print(f"wrote {Path(args.out) / FILE}: the Stage III candidate of {args.population} "
              f"({document['training']['env_steps']:,} environment steps of training behind it)")
        return 0
    engine = open_database(args.db, read_only=True, create_hint=READ_HINT)  # a missing one makes no folder
    try:
        output_folder(args.out, "--out")
        document = export_population(engine, args.population, args.out, run=args.run)
        curves = run_learning_curves_png(engine, document["run"])
    finally:
        engine.dispose()
    print(f"wrote {Path(args.out) / FILE}: {len(document['members'])} members of population "
          f"{document['population']!r} (run {document['run']!r})")
    if curves is not None:
        (Path(args.out) / CURVES_FILE).write_bytes(curves)
        print(f"wrote {Path(args.out) / CURVES_FILE}: the learning curve of each member its run trained")
    return 0


def relocate_command(args: argparse.Namespace) -> int:
    from league.store.db import READ_HINT, open_database
    from league.store.relocate import DEFAULT_SEARCH, relocate

    roots = args.search or list(DEFAULT_SEARCH)
    for root in roots:
        if not Path(root).is_dir():
            raise UserError(f"--search {root!r} is not a folder")
    engine = open_database(args.db, create=False, create_hint=READ_HINT)
    try:
        done = relocate(engine, roots)
    finally:
        engine.dispose()
    for line in done["moved"]:
        print(f"moved {line}")
    for line in done["missing"]:
        print(f"still missing {line}")
    print(f"{len(done['moved'])} checkpoints found under {', '.join(roots)}; {len(done['missing'])} still missing")
    return 0


def bench_command(args: argparse.Namespace) -> int:
    from league.meta.bench_solvers import bench_solvers

    report = bench_solvers(args.sizes, args.repeats, args.seed)
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{'n':>5} {'psro_nash s':>12} {'maxent_nash s':>14} {'highs_lp s':>11} {'max exploitability':>19}")
    for row in report["results"]:
        worst = max(row["psro_nash"]["max_exploitability"], row["maxent_nash"]["max_exploitability"])
        print(
            f"{row['n']:>5} {row['psro_nash']['seconds']:>12.4f} {row['maxent_nash']['seconds']:>14.4f} "
            f"{row['highs_lp_seconds']:>11.4f} {worst:>19.2e}"
        )
    print("targets met" if report["targets_met"] else f"targets missed: {report['targets']}")
    return 0


def bench_exploiters_command(args: argparse.Namespace) -> int:
    from league.running.matchup import resolve
    from league.studies.bench_exploiters import bench_exploiters
    from league.studies.exploitability import KINDS, job_target

    engines = []

    def engine():
        from league.store.db import READ_HINT, open_database

        engines.append(open_database(args.db, read_only=True, create_hint=READ_HINT))
        return engines[-1]

    try:
        target = job_target(resolve(args.target, engine))
    finally:
        for opened in engines:
            opened.dispose()
    report = bench_exploiters(target, args.kinds or list(KINDS), args.updates, args.warmup, args.games,
                              args.rollout_steps, processes=args.processes,
                              log=None if args.json else lambda line: print(line, flush=True))
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{'kind':>8} {'alone steps/s':>14} {'side by side':>13} {'bound':>8} {'ratio':>6}")
    for kind, row in report["kinds"].items():
        print(f"{kind:>8} {row['alone_steps_per_s']:>14.0f} {row['side_by_side_steps_per_s']:>13.0f} "
              f"{row['bound_steps_per_s']:>8.0f} {row['side_by_side_to_bound']:>6.3f}")
    print("targets met" if report["targets_met"] else f"targets missed: each ratio at least {report['target_ratio']}")
    return 0


def _read_json(path: Path) -> Any:
    if path.is_dir():
        raise UserError(f"matrix file {str(path)!r} is a folder; name a JSON file")
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"matrix file {str(path)!r} does not exist") from None
    except UnicodeDecodeError:
        raise UserError(f"matrix file {str(path)!r} is not text (JSON is UTF-8 text)") from None
    except RecursionError:
        raise UserError(f"matrix file {str(path)!r} nests too deeply; a matrix is a list of rows of numbers") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"matrix file {str(path)!r} is not JSON: {exc}") from None


def _league_state(session: Session, run_id: int | None) -> dict[str, Any]:
    from league.evaluation.matrix import load_counts
    from league.store.models import ExploitabilityEvaluation
    from league.store.registry import get_run, latest_meta_strategy, latest_run

    run = get_run(session, run_id) if run_id is not None else latest_run(session)
    if run is None:
        return {"run": None, "populations": []}
    populations = []
    for population in run.populations:
        members = [m.policy for m in population.members]
        counts = load_counts(session, [p.id for p in members])
        strategy = latest_meta_strategy(session, population.id)
        populations.append(
            {
                "id": population.id,
                "name": population.name,
                "solver": population.solver,
                "members": [
                    {"id": p.id, "name": p.name, "kind": p.kind, "stage": p.stage, "role": p.role, "skill": p.skill,
                     "league_role": p.league_role}
                    for p in members
                ],
                "win_rates": _nan_to_none(counts.win_rates()),
                "decisive_rates": _nan_to_none(counts.decisive_rates()),
                "wins": counts.wins.tolist(),
                "draws": counts.draws.tolist(),
                "losses": counts.losses.tolist(),
                "episodes": counts.episodes.tolist(),
                "meta_strategy": None
                if strategy is None
                else {
                    "iteration": strategy.iteration,
                    "solver": strategy.solver,
                    "policy_ids": strategy.policy_ids,
                    "weights": strategy.weights,
                },
            }
        )
    evaluation = session.scalars(sa.select(ExploitabilityEvaluation).where(
        ExploitabilityEvaluation.run_id == run.id)).first()
    return {
        "run": {"id": run.id, "name": run.name, "status": run.status, "created_at": run.created_at.isoformat()},
        "populations": populations,
        "exploitability": None if evaluation is None else evaluation.results or None,
    }


def _nan_to_none(matrix: np.ndarray) -> list[list[float | None]]:
    return [[None if math.isnan(v) else float(v) for v in row] for row in matrix]


def _print_state(report: dict[str, Any]) -> None:
    run = report["run"]
    if run is None:
        print("no runs in this database")
        return
    print(f"run {run['id']} {run['name']!r} ({run['status']}, created {run['created_at']})")
    for population in report["populations"]:
        members = population["members"]
        print(f"\npopulation {population['id']} {population['name']!r}: {len(members)} members, {population['solver']}")
        strategy = population["meta_strategy"]
        weights = dict(zip(strategy["policy_ids"], strategy["weights"], strict=True)) if strategy else {}
        if strategy:
            print(f"meta-strategy at iteration {strategy['iteration']} ({strategy['solver']})")
        width = max([4, *(len(m["name"]) for m in members)])  # names in full: they tell members apart
        header = "".join(f"{m['id']:>8}" for m in members)
        for key, what in (("win_rates", "win rate against"), ("decisive_rates", "decisive against")):
            if key == "decisive_rates":
                print("  decisive rate: W / (W + L), draws left out; above, draws count as half")
            print(f"  {'id':>6} {'name':<{width}} {'kind':<10} {'weight':>7} | {what:<16} {header}")
            for member, rates in zip(members, population[key], strict=True):
                weight = f"{weights[member['id']]:.3f}" if member["id"] in weights else "-"
                cells = "".join(f"{'-' if r is None else f'{r:.3f}':>8}" for r in rates)
                print(f"  {member['id']:>6} {member['name']:<{width}} {member['kind']:<10} {weight:>7} | "
                      f"{' ' * 17}{cells}")
    if report.get("exploitability"):
        from league.cli.exploitability_commands import print_summary

        print()
        print_summary(report["exploitability"])
