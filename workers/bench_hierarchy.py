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
    import time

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

    def round_(k: int) -> tuple[float, float, int]:
        nonlocal state
        start = time.perf_counter()
        got = rollouts.collect_high_level(state, [{"kind": "random"}], [1.0], rollout_steps, seed=seed + k,
                                          reset=False)
        middle = time.perf_counter()
        learner.update(got["events"])
        state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
        return middle - start, time.perf_counter() - middle, len(got["events"])

    figures = interleaved(rollouts, batch, rollout_steps, updates, round_)
    return {"batch": batch, "threads": nthread, "rollout_steps": rollout_steps, "updates": updates,
            "raw_steps_per_s": figures["raw_steps_per_s"], "stage2_steps_per_s": figures["steps_per_s"],
            "ratio": figures["ratio"], "update_share": figures["update_share"],
            "transitions_per_update": figures["transitions_per_update"]}


def interleaved(rollouts, batch: int, rollout_steps: int, rounds: int, round_) -> dict:
    """Rounds alternating bare `mujoco.rollout` of `rollouts`' world (hover actions) with one
    collection and update, `round_(k)` -> (collection s, update s, transitions): median rates."""
    import time

    bare = BareRollout(rollouts.game.sim, rollouts.game.sim.state,
                       prt_to_ctrl(np.full((batch, rollouts.game.n, 4), HOVER_ACTION)))
    raw, ours, collect_s, update_s, transitions = [], [], 0.0, 0.0, 0
    for k in range(rounds):
        start = time.perf_counter()
        for _ in range(rollout_steps):
            bare.step()
        raw.append(rollout_steps / (time.perf_counter() - start))
        c, u, n = round_(k)
        collect_s, update_s, transitions = collect_s + c, update_s + u, transitions + n
        ours.append(rollout_steps / (c + u))
    bare.close()
    rollouts.game.close()
    raw_rate, our_rate = float(np.median(raw)), float(np.median(ours))
    return {"raw_steps_per_s": round(batch * raw_rate, 1), "steps_per_s": round(batch * our_rate, 1),
            "ratio": round(our_rate / raw_rate, 4), "update_share": round(update_s / (collect_s + update_s), 4),
            "transitions_per_update": round(transitions / rounds, 1)}


def bench_stage3(batch: int = 256, nthread: int | None = None, rollout_steps: int = 100, updates: int = 3,
                 skill: str = "set", seed: int = 0) -> dict:
    """Stage III's loop on one machine: a refinement's collection in the live game (the shipped
    Stage II leader's copy with `skill` under training, sampled, against the Bot; every other skill
    inferred) and its two updates (the skill's PPO, the high level's MAPPO), against bare
    `mujoco.rollout` of the same world and batch. Rounds alternate between the two."""
    import json
    import time

    from workers import checkpoint, highlevel
    from workers.config import PPOConfig
    from workers.mappo import HighLevelPPO
    from workers.ppo import PPO
    from workers.rollout import Rollouts
    from workers.stage3 import REFINE_DEFAULTS, start_trainee, update_from_events
    from workers.trainee import trainee_state

    nthread = nthread or os.cpu_count() or 1
    torch.set_num_threads(1)
    shipped = checkpoint.REPO / "checkpoints" / "league" / "stage2"
    leader = max(json.loads((shipped / "population.json").read_text())["members"], key=lambda m: m["weight"])
    policy, _ = highlevel.load(shipped / leader["checkpoint"])
    hl_learner = HighLevelPPO(policy.train())
    trainee, reference, config = start_trainee(skill, PPOConfig(**REFINE_DEFAULTS))
    skill_learner = PPO(trainee, config)
    rollouts = Rollouts(batch, nthread=nthread)
    opponents = [{"kind": "bot"}]

    def collect(steps: int, k: int, reset: bool) -> dict:
        state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()}
        refine = {"kl_coef": 1e-4, "trainees": {skill: trainee_state(trainee, skill, skill, config, reference)}}
        return rollouts.collect_high_level(state, opponents, [1.0], steps, seed=seed + k, reset=reset, refine=refine)

    collect(20, 0, True)  # warm-up

    def round_(k: int) -> tuple[float, float, int]:
        start = time.perf_counter()
        got = collect(rollout_steps, k + 1, False)
        middle = time.perf_counter()
        hl_learner.update(got["events"])
        update_from_events(skill_learner, got["skill_events"][skill])
        return middle - start, time.perf_counter() - middle, len(got["skill_events"][skill])

    figures = interleaved(rollouts, batch, rollout_steps, updates, round_)
    return {"batch": batch, "threads": nthread, "rollout_steps": rollout_steps, "updates": updates, "skill": skill,
            "raw_steps_per_s": figures["raw_steps_per_s"], "stage3_steps_per_s": figures["steps_per_s"],
            "ratio": figures["ratio"], "update_share": figures["update_share"],
            "skill_transitions_per_update": figures["transitions_per_update"]}
