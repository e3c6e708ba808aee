"""`hcsp replay inspect`, `hcsp replay plot`, `hcsp replay chain` and `hcsp bench replay`."""

from __future__ import annotations

import argparse
import json

from sim import cli_args


def _as_json(result: dict, args: argparse.Namespace) -> bool:
    """With --json, prints `result` as one JSON object and says so; the command then prints nothing more."""
    if args.json:
        print(json.dumps(result))
    return args.json


def _inspect(args: argparse.Namespace) -> int:
    from workers.replay_read import inspect_replay

    result = inspect_replay(args.file)
    if _as_json(result, args):
        return 0
    print(f"{result['file']}: {result['control_steps']} control steps, {result['duration_s']:.2f} s")
    for key, value in result["metadata"].items():
        print(f"  {key}: {value}")
    print("channels:")
    for topic, info in result["channels"].items():
        print(f"  {topic:14s} {info['schema']:26s} {info['encoding']:9s} {info['messages']} messages")
    print("timeline:")
    for event in result["timeline"]:
        details = ", ".join(f"{k}={v}" for k, v in event.items() if k not in ("type", "time_s") and v is not None)
        print(f"  {event['time_s']:7.3f} s  {event['type']:13s} {details}")
    outcome = result["outcome"]
    print(f"outcome: {outcome['reason']}, winner {outcome['winner']}" if outcome else "outcome: (not finished)")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from matplotlib.backend_bases import FigureCanvasBase

    from sim.paths import output_file
    from workers.replay_read import plot_replay

    formats = [f".{suffix}" for suffix in FigureCanvasBase.get_supported_filetypes()]
    print(f"wrote {plot_replay(args.file, output_file(args.out, '--out', formats), what='--out')}")
    return 0


def _chain(args: argparse.Namespace) -> int:
    from workers.replay_chain import hit_chain

    result = hit_chain(args.folder, args.side)
    if _as_json(result, args):
        return 0
    print(f"{result['folder']}: {result['points']} points, side {result['side']}'s hits but the serve")
    for role, entry in result["roles"].items():
        print(f"{role}: {entry['hits']} hits")
        for what, n in entry["next"].items():
            print(f"  {n:6d} ({n / entry['hits']:4.0%})  {what}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from workers.replay_bench import bench_replay

    result = bench_replay(batch=args.batch, rate=args.rate, seconds=args.seconds)
    if not _as_json(result, args):
        print("\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def register(add) -> None:
    p = add("replay", "inspect",
            "metadata, channels, message counts, duration, event timeline and outcome of an MCAP replay")
    p.add_argument("file", help="the MCAP replay to read")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_inspect)

    p = add("replay", "plot", "draw a rally: top and side views of ball and drone paths, hits and the fault")
    p.add_argument("file", help="the MCAP replay to draw")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.set_defaults(func=_plot)

    p = add("replay", "chain", "over a folder of replays, what came after each hit of a side's FirstPass, "
                                "SecPass and attacker (its team's skills as the game measures them)")
    p.add_argument("folder", help="a folder of MCAP replays (hcsp eval matchup A B --replays DIR)")
    p.add_argument("--side", default="a", help="the matchup's side whose team is counted: a (default) or b")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_chain)

    p = add("bench", "replay", "cost of MCAP logging at a sampling rate, and file size per simulated minute")
    p.add_argument("--batch", type=cli_args.worlds, default=256, help="games stepped together (default 256)")
    p.add_argument("--rate", type=float, default=None, help="episodes logged (default: the rollout default)")
    p.add_argument("--seconds", type=cli_args.seconds, default=6.0,
                   help="measuring time in seconds, split over interleaved rounds (default 6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)
