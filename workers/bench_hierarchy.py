"""`hcsp bench hierarchy` and `hcsp bench stage2`: the live game with both teams' controllers and
skill inference (and Stage II's update) against bare `mujoco.rollout` of the same world and batch,
in one run (interleaved rounds)."""

from __future__ import annotations

import os

import numpy as np
import torch

from sim.batch import prt_to_ctrl
from sim.bench import BareRollout, compare
from sim.game import VolleyballGame
from sim.spec import HOVER_ACTION
from workers.hierarchy import Bot, load_pool_skills
from workers.team_controller import TeamController


def bench_hierarchy(batch: int = 256, nthread: int | None = None, seconds: float = 6.0, seed: int = 0) -> dict:
    """Bot against Bot: every control step asks the high levels at events, runs each drone's
    active skill (one forward pass per skill over both teams) and steps the game."""
    nthread = nthread or os.cpu_count() or 1
    torch.set_num_threads(1)
    skills, _ = load_pool_skills()
    game = VolleyballGame(batch, seed=seed, nthread=nthread)
    view = game.reset()
    controller = TeamController(batch, skills)
    controller.new_points(np.arange(batch), game.serving.copy())
    players = [Bot()]
    seats = np.zeros((batch, 2), dtype=np.int64)
    counts = {"points": 0, "steps": 0, "forward_passes": 0}

    def live() -> None:
        nonlocal view
        actions = controller.act(view, seats, players)
        step = game.step(actions)
        controller.observe(step, game.serving)
        view = step.view
        counts["points"] += int(step.done.sum())
        counts["steps"] += 1
        counts["forward_passes"] += len(np.unique(controller.last_skill))

    for _ in range(50):  # into the rally: serves, receives and sets under way
        live()
    bare = BareRollout(game.sim, game.sim.state, prt_to_ctrl(controller.act(view, seats, players)))
    raw, ours = compare(bare.step, live, seconds)
    bare.close()
    game.close()
    return {"batch": batch, "threads": nthread, "torch_threads": 1,
            "raw_steps_per_s": round(batch * raw, 1), "hierarchy_steps_per_s": round(batch * ours, 1),
            "ratio": round(ours / raw, 4), "points_finished": counts["points"],
            "skill_forward_passes_per_step": round(counts["forward_passes"] / max(counts["steps"], 1), 2)}


def bench_stage2(batch: int = 256, nthread: int | None = None, rollout_steps: int = 100, updates: int = 3,
                 seed: int = 0) -> dict:
    """Stage II's loop on one machine: collection of the high level's event transitions in the live
    game (both teams' skills inferred, a random opponent) and its MAPPO update, against bare
    `mujoco.rollout` of the same world and batch. Rounds alternate between the two."""

    from workers.highlevel import HighLevelPolicy
    from workers.mappo import HighLevelPPO
    from workers.rollout import Rollouts

    nthread = nthread or os.cpu_count() or 1
    torch.set_num_threads(1)
    rollouts = Rollouts(batch, nthread=nthread)
    policy = HighLevelPolicy()
    learner = HighLevelPPO(policy)
    state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
    rollouts.collect_high_level(state, [{"kind": "random"}], [1.0], 20, seed=seed, reset=True)  # warm-up

    def collect(k: int) -> dict:
        return rollouts.collect_high_level(state, [{"kind": "random"}], [1.0], rollout_steps, seed=seed + k,
                                           reset=False)

    def update(got: dict, stale: bool) -> int:
        nonlocal state
        learner.update(got["events"], stale=stale)
        state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
        return len(got["events"])

    figures = interleaved(rollouts.game, batch, rollout_steps, updates, collect, update)
    rollouts.game.close()
    return {"batch": batch, "threads": nthread, "rollout_steps": rollout_steps, "updates": updates,
            "stage2_steps_per_s": figures["steps_per_s"], **figures}


def interleaved(game: VolleyballGame, batch: int, rollout_steps: int, rounds: int, collect, update,
                submit=None, balanced=None) -> dict:
    """Rounds alternating bare `mujoco.rollout` of `game`'s world (hover actions) with the loop:
    `collect(k)` -> what `update(got, stale)` learns from (returning its transitions). First serial
    rounds (collect, then update), then overlapped ones (each update beside the next collection,
    one update stale): with `submit(k)` (a collection in other processes, `workers.shards`: its
    `.result()` waits) the update runs here while it collects; without, on a thread beside
    `collect`. With `balanced(share)` (the same collection in shards pinned one per core, the
    first cut by `share`: the stale updates' core time in the even shards' overlapped rounds over
    the serial rounds' collection's, `workers.shards.split`), overlapped rounds again in those
    (`overlap`; the even shards' are `overlap_even`). Median rates, and the loop against its bound
    on this machine's cores from each part's core time (`workers.bench.loop_bound`, the shards'
    own included): the physics (bare rollout's core time per step), the rest of the collection
    (skill inference, the game, the referee) and the update."""
    import time
    from concurrent.futures import ThreadPoolExecutor

    from workers.bench import cores, loop_bound

    n_cores = cores()  # before any shards pin this process
    bare = BareRollout(game.sim, game.sim.state, prt_to_ctrl(np.full((batch, game.n, 4), HOVER_ACTION)))
    raw, serial, collecting, updating, overlapped = [], [], [], [], []
    cpu = {"physics": 0.0, "collection": 0.0, "update": 0.0}
    transitions = 0

    def timed(work, *args):
        wall, core = time.perf_counter(), time.process_time()
        value = work(*args)
        return value, time.perf_counter() - wall, time.process_time() - core

    for k in range(rounds):
        _, wall, core = timed(lambda: [bare.step() for _ in range(rollout_steps)])
        raw.append(rollout_steps / wall)
        cpu["physics"] += core
        got, c, c_core = timed(collect, k)
        n, u, u_core = timed(update, got, False)
        transitions += n
        serial.append(rollout_steps / (c + u))
        collecting.append(rollout_steps / c)
        updating.append(rollout_steps / u)
        cpu["collection"] += c_core + got.get("cpu_s", 0.0)
        cpu["update"] += u_core
    def overlap_rounds(submit, first: int) -> tuple[list[float], float]:
        """The rounds' rates, and the core time of their (stale) updates."""
        rates, pending, update_core = [], submit(first), 0.0
        for k in range(rounds):
            start = time.perf_counter()
            got = pending.result()
            pending = submit(first + 1 + k)  # beside the update of the collection just taken
            _, _, core = timed(update, got, True)
            update_core += core
            rates.append(rollout_steps / (time.perf_counter() - start))
        pending.result()
        return rates, update_core

    even, share = [], None
    if submit is not None:
        overlapped, stale_core = overlap_rounds(submit, rounds)
        if balanced is not None:  # the caller's load beside a collection: a stale update's core time
            even, share = overlapped, stale_core / max(cpu["collection"], 1e-9)
            overlapped, _ = overlap_rounds(balanced(share), 2 * rounds + 1)
    else:
        with ThreadPoolExecutor(1, thread_name_prefix="update") as learner:
            got = collect(rounds)
            for k in range(rounds):
                start = time.perf_counter()
                running = learner.submit(update, got, True)
                got = collect(rounds + 1 + k)  # beside the update of the previous collection
                running.result()
                overlapped.append(rollout_steps / (time.perf_counter() - start))
    bare.close()
    rate = {name: batch * float(np.median(v)) for name, v in
            (("raw", raw), ("serial", serial), ("collection", collecting), ("update", updating),
             ("overlap", overlapped), *((("overlap_even", even),) if even else ()))}
    steps = rounds * rollout_steps * batch
    physics = min(cpu["physics"], cpu["collection"])  # the collection's physics costs what bare rollout does
    bound = loop_bound(steps, {"physics": physics, "skills_and_game": cpu["collection"] - physics,
                               "update": cpu["update"]},
                       {name: rate[name] for name in ("serial", "overlap", "overlap_even") if name in rate}, n_cores)
    return {"raw_steps_per_s": round(rate["raw"], 1), "steps_per_s": round(rate["serial"], 1),
            "ratio": round(rate["serial"] / rate["raw"], 4),
            "update_share": round(cpu["update"] / (cpu["collection"] + cpu["update"]), 4),
            "transitions_per_update": round(transitions / rounds, 1),
            "collect_alone_steps_per_s": round(rate["collection"], 1),
            "update_alone_steps_per_s": round(rate["update"], 1),
            "serial_steps_per_s": round(rate["serial"], 1), "overlap_steps_per_s": round(rate["overlap"], 1),
            **({"overlap_even_steps_per_s": round(rate["overlap_even"], 1), "caller_share": round(share, 4)}
               if even else {}), **bound}


def bench_stage3(batch: int = 256, nthread: int | None = None, rollout_steps: int = 100, updates: int = 3,
                 skill: str = "set", seed: int = 0, processes: int | None = None) -> dict:
    """Stage III's loop on one machine: a refinement's collection in the live game (the shipped
    Stage II leader's copy with `skill` under training, sampled, against the Bot; every other skill
    inferred) and its two updates (the skill's PPO, the high level's MAPPO), against bare
    `mujoco.rollout` of the same world and batch. Rounds alternate between the two.

    The collection runs as a league refinement runs it: in `processes` child processes of one
    MuJoCo thread each (`workers.shards`; default one per core, the `[stage3] processes` of a
    two-core machine), each update here beside the next collection. `processes = 1` collects in
    this process on `nthread` MuJoCo threads, the update on a thread beside it."""

    from workers import checkpoint, highlevel
    from workers.bench import cores
    from workers.config import PPOConfig
    from workers.mappo import HighLevelPPO
    from workers.ppo import PPO
    from workers.rollout import Rollouts
    from workers.shards import ShardedRollouts
    from workers.stage3 import REFINE_DEFAULTS, start_trainee, update_from_events
    from workers.trainee import trainee_state

    nthread = nthread or os.cpu_count() or 1
    processes = processes or cores()
    torch.set_num_threads(1)
    policy, _ = highlevel.load(checkpoint.shipped_stage2_leader())
    hl_learner = HighLevelPPO(policy.train())
    trainee, reference, config = start_trainee(skill, PPOConfig(**REFINE_DEFAULTS))
    skill_learner = PPO(trainee, config)
    if processes > 1:
        rollouts = ShardedRollouts(batch, processes)
        game = VolleyballGame(batch, seed=seed, nthread=nthread)  # for the bare rollout
    else:
        rollouts = Rollouts(batch, nthread=nthread)
        game = rollouts.game
    opponents = [{"kind": "bot"}]

    def arguments(steps: int, k: int, reset: bool) -> tuple[tuple, dict]:
        state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
        refine = {"kl_coef": 1e-4, "trainees": {skill: trainee_state(trainee, skill, skill, config, reference)}}
        return (state, opponents, [1.0], steps), {"seed": seed + k, "reset": reset, "refine": refine}

    def collect(k: int, steps: int = rollout_steps, reset: bool = False) -> dict:
        args, kwargs = arguments(steps, k + 1, reset)
        return rollouts.collect_high_level(*args, **kwargs)

    def submit(k: int):
        args, kwargs = arguments(rollout_steps, k + 1, False)
        return rollouts.submit_high_level(*args, **kwargs)

    collect(-1, 20, True)  # warm-up

    def update(got: dict, stale: bool) -> int:
        hl_learner.update(got["events"], stale=stale)
        update_from_events(skill_learner, got["skill_events"][skill], stale=stale)
        return len(got["skill_events"][skill])

    shards = []

    def balanced(share: float):
        """Overlapped rounds' collections in shards pinned one per core, the first cut by `share`."""
        nonlocal rollouts
        rollouts.close()
        rollouts = ShardedRollouts(batch, processes, caller_share=share)
        shards.extend(rollouts.sizes)
        collect(-1, 20, True)  # warm-up of the new processes
        return submit

    try:
        figures = interleaved(game, batch, rollout_steps, updates, collect, update,
                              submit if processes > 1 else None, balanced if processes > 1 else None)
    finally:
        game.close()
        if processes > 1:
            rollouts.close()
    if shards:
        figures["balanced_games_per_shard"] = shards
    return {"batch": batch, "threads": nthread, "processes": processes, "rollout_steps": rollout_steps,
            "updates": updates, "skill": skill, "stage3_steps_per_s": figures["steps_per_s"],
            "skill_transitions_per_update": figures["transitions_per_update"], **figures}
