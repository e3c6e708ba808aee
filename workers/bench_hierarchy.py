"""`hcsp bench hierarchy`: the live game with both teams' controllers and skill inference against
bare `mujoco.rollout` of the same world and batch, in one run (interleaved rounds)."""

from __future__ import annotations

import os

import numpy as np
import torch

from sim.batch import prt_to_ctrl
from sim.bench import BareRollout, compare
from sim.game import VolleyballGame
from workers.hierarchy import Bot, TeamController, load_pool_skills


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
