"""Commands of the learning room: `hcsp train skill`, `hcsp eval skill`, `hcsp bench train`."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from sim import cli_args
from sim.errors import UserError
from sim.paths import output_folder
from workers.sides import BUILT_IN


class SkillNames:
    """The Stage I skills' names (`sim.tasks.TASKS`) as argparse choices, read only when help or an
    error needs them, so that `hcsp` starts without loading MuJoCo."""

    def _names(self) -> list[str]:
        from sim.tasks import TASKS

        return list(TASKS)

    def __iter__(self):
        return iter(self._names())

    def __contains__(self, name: object) -> bool:
        return name in self._names()


def _train(args: argparse.Namespace) -> int:
    from sim.tasks import task_class
    from workers.config import load_config
    from workers.skills import train_skill

    task_class(args.name)  # an unknown skill is an error before anything starts
    config = load_config(args.name, args.config)
    if args.envs:
        config.envs = args.envs
    out = output_folder(args.out or f"runs/skills/{args.name}", "--out")
    result = train_skill(args.name, config, args.steps, out)
    print(json.dumps({k: result[k] for k in ("skill", "checkpoint", "steps", "wall_time_s", "success_rate",
                                             "mean_return")}))
    return 0


def _eval(args: argparse.Namespace) -> int:
    from workers import checkpoint
    from workers.config import load_config
    from workers.skills import evaluate_skill

    config = load_config(args.name, args.config)
    path = Path(args.checkpoint)
    if args.ship:  # copy first, then evaluate the copy: the figures are those of the shipped file
        checkpoint.load(path, skill=args.name)  # a file that is no checkpoint of this skill is never shipped
        target = checkpoint.SHIPPED / f"{args.name}.pt"
        target.parent.mkdir(parents=True, exist_ok=True)
        if path.resolve() != target.resolve():
            shutil.copyfile(path, target)
        path = target
    result = evaluate_skill(args.name, path, args.episodes, args.seed, config)
    if args.ship:
        _, manifest, _ = checkpoint.load(path, skill=args.name)
        checkpoint.record_shipped(args.name, path, {
            "steps": manifest["steps"], "wall_time_s": round(manifest["wall_time_s"], 1),
            "success_rate": result["success_rate"], "in_court_rate": result["in_court_rate"],
            "median_target_error_m": result["median_target_error_m"], "eval_episodes": args.episodes,
            "eval_seed": args.seed, "chained_with": result["chained_with"],
        })
        result["shipped"] = str(path)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['skill']}: success {result['success_rate']:.3f} over {result['episodes']} episodes "
              f"(seed {result['seed']}), median target error {result['median_target_error_m']}")
        if result["in_court_rate"] is not None:
            print(f"  legal hits landing in the other court: {result['in_court_rate']:.3f}")
        for why, count in result["failures"].items():
            print(f"  {why}: {count}")
    return 0


def _eval_chain(args: argparse.Namespace) -> int:
    from workers.config import load_config
    from workers.skills import evaluate_chain

    result = evaluate_chain(args.episodes, args.seed, load_config("chain", args.config), opening=args.opening,
                            bank_size=args.bank_size)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"rally chain, {result['episodes']} episodes (seed {result['seed']}), from the frozen {args.opening}'s hit:")
    for name, link in result["links"].items():
        rate = link["rate_given_previous"]
        shown = "n/a" if rate is None else f"{rate:.3f}"
        print(f"  {name}: {shown} ({link['succeeded']} of {link['given_previous']} given the previous link), "
              f"median target error {link['median_target_error_m']}")
    print(f"  whole chain: {result['whole_chain_rate']:.3f}")
    for why, count in result["endings"].items():
        print(f"  ended by {why}: {count}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from workers.bench import bench_train

    result = bench_train(args.skill, envs=args.envs, updates=args.updates, threads=args.threads)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def _bench_rollout(args: argparse.Namespace) -> int:
    from workers.bench_rollout import bench_rollout

    result = bench_rollout(games=args.games, steps=args.steps, rounds=args.rounds, high_level=args.high_level)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def _bench_hierarchy(args: argparse.Namespace) -> int:
    from workers.bench_hierarchy import bench_hierarchy

    result = bench_hierarchy(batch=args.batch, nthread=args.threads, seconds=args.seconds)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def opponent_sides(texts: list[str]) -> tuple[list[dict], list[float]]:
    """The opponents that `--opponent` names, and their weights: each argument an equal share of
    the mixture, a population.json's share split over its members by their weights."""
    from sim.options import DEFAULT_POOL
    from workers import checkpoint, highlevel
    from workers.hierarchy import is_high_level
    from workers.population_file import flat_spec, load_population_side, member

    specs, weights = [], []
    for text in texts:
        if text in BUILT_IN:
            specs.append({"kind": text})
            weights.append(1.0)
        elif text.endswith(".json"):
            _, sides, shares = load_population_side(text)  # checks every checkpoint's sha256
            specs += [s if is_high_level(s) else flat_spec(s) for s in sides]
            weights += shares
        elif checkpoint.checkpoint_kind(checkpoint.read_manifest(text)[0]) == "flat":
            specs.append(flat_spec(member("flat", text)))  # a bad file is an error now, naming it
            weights.append(1.0)
        else:
            highlevel.load(text, head_sizes=DEFAULT_POOL.head_sizes)
            specs.append({"kind": "high_level", "path": str(Path(text).resolve())})
            weights.append(1.0)
    return specs, [w / len(texts) for w in weights]


def _train_high_level(args: argparse.Namespace) -> int:
    from workers.mappo import HighLevelPPOConfig
    from workers.stage2 import train_high_level

    if not args.lr > 0:
        raise UserError(f"--lr must be a positive number, got {args.lr}")
    opponents, weights = opponent_sides(args.opponent or ["random"])
    result = train_high_level(opponents, args.steps, output_folder(args.out, "--out"), games=args.games,
                              rollout_steps=args.rollout_steps, seed=args.seed,
                              reallocation=not args.no_reallocation, ppo=HighLevelPPOConfig(lr=args.lr),
                              nthread=args.threads, weights=weights)
    print(json.dumps(result))
    return 0


def _bench_stage2(args: argparse.Namespace) -> int:
    from workers.bench_hierarchy import bench_stage2

    result = bench_stage2(batch=args.batch, nthread=args.threads, rollout_steps=args.rollout_steps,
                          updates=args.updates)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def _bench_stage3(args: argparse.Namespace) -> int:
    from workers.bench_hierarchy import bench_stage3

    result = bench_stage3(batch=args.batch, nthread=args.threads, rollout_steps=args.rollout_steps,
                          updates=args.updates, skill=args.skill, processes=args.processes)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


def register(add) -> None:
    from workers import replay_commands

    replay_commands.register(add)
    p = add("train", "skill", "train one Stage I skill with PPO (resumes from OUT/last.pt)")
    p.add_argument("name", metavar="NAME", choices=SkillNames(), help="the skill: %(choices)s")
    p.add_argument("--config", help="TOML overriding PPO values and reward weights")
    p.add_argument("--steps", type=cli_args.steps, default=20_000_000, help="environment steps (default 2e7)")
    p.add_argument("--envs", type=cli_args.worlds, help="parallel worlds (default from the config: 512)")
    p.add_argument("--out", help="output folder (default runs/skills/NAME)")
    p.set_defaults(func=_train)

    p = add("train", "high-level", "train a high level by MAPPO with sample reallocation against fixed opponents "
                                  "(resumes from OUT/last.pt)")
    p.add_argument("--opponent", action="append", metavar="SIDE",
                   help="bot, paper_bot, random, a high-level or flat checkpoint or a population.json (its members "
                        "by their weights, each with its own skills); repeat for an even mixture (default: random)")
    p.add_argument("--steps", type=cli_args.steps, default=2_000_000, help="environment steps (default 2e6)")
    p.add_argument("--games", type=cli_args.worlds, default=64, help="games stepped together (default 64)")
    p.add_argument("--rollout-steps", type=cli_args.count, default=200, help="control steps per update (default 200)")
    p.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (default 1e-4)")
    p.add_argument("--no-reallocation", action="store_true",
                   help="the ablation: every control step is a transition repeating the last choice")
    p.add_argument("--threads", type=cli_args.threads, default=1, help="MuJoCo threads (default 1)")
    p.add_argument("--seed", type=cli_args.seed, default=0,
                   help="seed of the network's start, the sampled choices and the games (default 0)")
    p.add_argument("--out", default="runs/high_level", help="output folder (default runs/high_level)")
    p.set_defaults(func=_train_high_level)

    p = add("eval", "skill", "success rate, median target error and failure counts of a skill checkpoint")
    p.add_argument("name", metavar="NAME", choices=SkillNames(), help="the skill: %(choices)s")
    p.add_argument("--checkpoint", required=True, metavar="PATH",
                   help="the checkpoint to evaluate (e.g. runs/skills/NAME/last.pt, checkpoints/skills/NAME.pt)")
    p.add_argument("--episodes", type=cli_args.count, default=500, help="episodes to play (default 500)")
    p.add_argument("--seed", type=cli_args.seed, default=0, help="seed of the episodes' starts (default 0)")
    p.add_argument("--config", help="TOML naming partner checkpoints ([partners]; default: the shipped ones)")
    p.add_argument("--ship", action="store_true",
                   help="copy to checkpoints/skills/NAME.pt and record it in the manifest with these figures")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_eval)

    p = add("eval", "chain", "a one-sided rally chain of the frozen skills (serve, receive, set, attack and "
                             "their hovers): each link's success rate given the previous link")
    p.add_argument("--from", dest="opening", choices=("serve", "attack"), default="serve",
                   help="the other team's hit the rallies start from: serve (then receive, set, attack) or "
                        "attack (then pass, set, attack); default serve")
    p.add_argument("--bank-size", type=cli_args.count, default=2048,
                   help="states recorded at each frozen skill's hit, the rallies' starts (default 2048)")
    p.add_argument("--episodes", type=cli_args.count, default=500,
                   help="rallies to play, one per world (default 500)")
    p.add_argument("--seed", type=cli_args.seed, default=0,
                   help="seed of the recorded states and the rallies' starts (default 0)")
    p.add_argument("--config", help="TOML naming other checkpoints than the shipped ones ([partners])")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_eval_chain)

    p = add("bench", "train", "PPO training throughput (collection + update) against bare mujoco.rollout, "
                              "serial and with each update overlapping the next collection")
    p.add_argument("--skill", default="serve", choices=SkillNames(), metavar="SKILL",
                   help="the skill whose training loop runs (default serve): %(choices)s")
    p.add_argument("--envs", type=cli_args.worlds, default=512, help="worlds stepped together (default 512)")
    p.add_argument("--updates", type=cli_args.count, default=16, help="PPO updates per measured loop (default 16)")
    p.add_argument("--threads", type=cli_args.threads, help="MuJoCo threads (default: the CPU count)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)

    p = add("bench", "rollout", "env steps/s with 1 and 2 RolloutWorkers (one MuJoCo thread each), speedup, waiting")
    p.add_argument("--games", type=cli_args.worlds, default=16, help="games per worker (default 16)")
    p.add_argument("--steps", type=cli_args.count, default=64, help="control steps per call (default 64)")
    p.add_argument("--rounds", type=cli_args.count, default=8,
                   help="interleaved measured rounds (one call per worker; default 8)")
    p.add_argument("--high-level", action="store_true",
                   help="Stage II's collection (event transitions in the live game) instead of flat PPO data")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench_rollout)

    p = add("bench", "hierarchy", "the live game, Bot against Bot (both teams' controllers and skill inference), "
                                  "against bare mujoco.rollout of the same world and batch")
    p.add_argument("--batch", type=cli_args.worlds, default=256, help="games stepped together (default 256)")
    p.add_argument("--threads", type=cli_args.threads, help="MuJoCo threads (default: the CPU count)")
    p.add_argument("--seconds", type=cli_args.seconds, default=6.0,
                   help="measuring time in seconds, split over interleaved rounds (default 6)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench_hierarchy)

    def loop_bench(stage: str, help_text: str, func):
        p = add("bench", stage, help_text)
        p.add_argument("--batch", type=cli_args.worlds, default=256, help="games stepped together (default 256)")
        p.add_argument("--threads", type=cli_args.threads, help="MuJoCo threads (default: the CPU count)")
        p.add_argument("--rollout-steps", type=cli_args.count, default=100,
                       help="control steps per update (default 100)")
        p.add_argument("--updates", type=cli_args.count, default=3,
                       help="rounds (collection + updates each; default 3)")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(func=func)
        return p

    loop_bench("stage2", "Stage II's loop: the high level's collection (skills inferred) and MAPPO update, "
                         "against bare mujoco.rollout of the same world and batch", _bench_stage2)
    p = loop_bench("stage3", "Stage III's loop: a refinement's collection (a skill sampled under training, the "
                             "others inferred) and its skill and high-level updates, against bare mujoco.rollout",
                   _bench_stage3)
    from sim.options import STAGE3_SKILLS

    p.add_argument("--skill", default="set", choices=STAGE3_SKILLS, help="the skill refined (default set)")
    p.add_argument("--processes", type=cli_args.bounded_int(1, 64, "a number of processes"),
                   help="processes the collection runs in, as a league refinement's [stage3] processes "
                        "(default: one per core); 1 collects in this process on --threads MuJoCo threads")
