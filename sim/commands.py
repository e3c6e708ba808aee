"""The simulator's commands: `hcsp sim ...`, `hcsp bench sim`, `hcsp demo`."""

from __future__ import annotations

import argparse
import json
import os

from sim import cli_args


def _export(args: argparse.Namespace) -> int:
    from sim.paths import output_file
    from sim.world import export_mjcf

    export_mjcf(output_file(args.path, "path", suffixes=[".xml"], bare=True), what="path")
    print(f"wrote {args.path}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from sim.calibrate import calibration_report

    report = calibration_report()
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"physics step {report['dt']} s x {report['substeps']} substeps per 50 Hz control step")
    for target in ("ball_racket", "ball_ground"):
        print(f"{target}: speed (m/s)  e mean  [min over contact phases, max]  penetration (m)")
        for row in report[target]:
            print(f"  {row['speed']:5.1f}  {row['e_mean']:.3f}  [{row['e_min']:.3f}, {row['e_max']:.3f}]"
                  f"  {row['max_penetration_m']:.4f}")
    print(f"no tunnelling at 15 m/s: {report['no_tunnelling_at_15_m_s']}")
    print(f"hover: largest altitude change over 2 s = {report['hover_max_altitude_error_m_2s']} m")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from sim.bench import bench_sim

    result = bench_sim(batch=args.batch, nthread=args.threads, seconds=args.seconds)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def _scenario(args: argparse.Namespace) -> int:
    from sim.scenario import load_scenario, run_scenario

    scenario = load_scenario(args.file)
    result = run_scenario(scenario).as_dict()
    if scenario.expect is not None:
        result["expected"] = scenario.expect.model_dump(exclude_none=True, mode="json")
        result["mismatches"] = scenario.expect.mismatches(result)
    if args.json:
        print(json.dumps(result))
    else:
        winner = "draw" if result["draw"] else f"team {result['winner']} wins"
        fault = "" if result["team"] is None else f", fault of team {result['team']}"
        fault += "" if result["drone"] is None else f" (drone {result['drone']})"
        print(f"{winner}: {result['reason']}{fault} at {result['time_s']:.3f} s; touches {result['touches']}")
        for line in result.get("mismatches", []):
            print(f"  not as expected: {line}")
    return 1 if result.get("mismatches") else 0


def _bench_game(args: argparse.Namespace) -> int:
    from sim.bench import bench_game

    result = bench_game(batch=args.batch, nthread=args.threads, seconds=args.seconds)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def _demo(args: argparse.Namespace) -> int:
    from sim.demo import print_summary, run_demo

    result = run_demo(seconds=args.seconds)
    print(json.dumps(result)) if args.json else print_summary(result)
    return 0


def _bench_arguments(p: argparse.ArgumentParser, what: str, seconds: float) -> None:
    p.add_argument("--batch", type=cli_args.worlds, default=256, help=f"{what} stepped together (default 256)")
    p.add_argument("--threads", type=cli_args.threads, default=min(os.cpu_count() or 1, cli_args.THREADS_MAX),
                   help="rollout threads (default: CPU count)")
    p.add_argument("--seconds", type=cli_args.seconds, default=seconds,
                   help=f"measuring time (default {seconds:g})")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def register(add) -> None:
    p = add("sim", "export-mjcf", "write the world as MJCF XML that mujoco.MjModel.from_xml_path loads")
    p.add_argument("path", help="output file ending in .xml, e.g. world.xml (or a device such as /dev/stdout)")
    p.set_defaults(func=_export)

    p = add("sim", "calibrate", "measure restitution (ball on racket and on ground), tunnelling and hover")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_calibrate)

    p = add("bench", "sim", "BatchSim against bare mujoco.rollout on the same model and substeps")
    _bench_arguments(p, "worlds", seconds=4.0)
    p.set_defaults(func=_bench)

    p = add("sim", "scenario", "run one game set up from a TOML file until its point ends (a rules debugger)")
    p.add_argument("file", help="scenario TOML (see sim/scenarios/ for one per rule)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_scenario)

    p = add("bench", "game", "the game step (physics, referee, observations) against bare mujoco.rollout")
    _bench_arguments(p, "games", seconds=6.0)
    p.set_defaults(func=_bench_game)

    p = add(None, "demo", "six drones hold their posts while the ball is served; prints a summary")
    p.add_argument("--seconds", type=cli_args.simulated_seconds, default=4.0,
                   help=f"simulated seconds (default 4, at most {cli_args.SIMULATED_MAX_S:g})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_demo)
