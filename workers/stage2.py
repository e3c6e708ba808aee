"""Stage II's learner on one machine: a high level trained by MAPPO against fixed opponents.

`hcsp train high-level` runs it: collect event transitions in the live game against opponents
drawn per point (high-level specs: the Bot, a random high level, checkpoints), update, repeat;
progress (JSON lines off a terminal), TensorBoard scalars and `progress.jsonl` in OUT, a
checkpoint every few minutes, resumed from `OUT/last.pt`. The win rate against the opponents is
counted over the points of the last updates (draws as half).
"""

from __future__ import annotations

import json
import time
from collections import deque
from pathlib import Path

import torch

from sim.options import DEFAULT_POOL
from workers import checkpoint, highlevel
from workers.mappo import HighLevelPPO, HighLevelPPOConfig
from workers.progress import ProgressLog
from workers.rollout import Rollouts

WINDOW = 20  # updates over which the win rate is counted


def pool_identity(refined: list[dict] | None = None) -> dict:
    """The skill pool a high level is built for: its options, each shipped skill's sha256, and the
    refined networks it grew by (Stage III: {"skill", "key", "sha256"}, in joining order)."""
    from sim.options import grown_pool

    pool = grown_pool([(r["skill"], r["key"]) for r in refined or []])
    skills = [{"skill": name, "sha256": checkpoint.file_sha256(checkpoint.shipped_checkpoint(name))}
              for name in DEFAULT_POOL.skills()]
    grown = [{"skill": r["skill"], "key": r["key"], "sha256": checkpoint.file_sha256(r["path"])}
             for r in refined or []]
    return {"heads": pool.describe(), "skills": skills, **({"refined": grown} if grown else {})}


def train_high_level(opponents: list[dict], steps: int, out: Path, games: int = 64, rollout_steps: int = 200,
                     seed: int = 0, reallocation: bool = True, ppo: HighLevelPPOConfig | None = None,
                     nthread: int = 1, checkpoint_every_s: float = 180.0, weights: list[float] | None = None,
                     own: dict | None = None, log=print) -> dict:
    """A fresh high level trained for `steps` environment steps against `opponents` (high-level
    specs) drawn per point by `weights` (uniform by default). `own` ({"refined", "skills"}, as a
    high-level spec holds them): the skill pool the learner plays in and the networks its drones
    run instead of the shipped ones (an exploiter over a target's own skills); the shipped pool
    and skills by default."""
    from sim.options import grown_pool

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    config = ppo or HighLevelPPOConfig()
    own = {k: v for k, v in (own or {}).items() if k in ("refined", "skills") and v}
    heads = grown_pool([(r["skill"], r["key"]) for r in own.get("refined", [])]).head_sizes
    policy = highlevel.HighLevelPolicy(heads)
    learner = HighLevelPPO(policy, config, seed=seed)
    last = out / "last.pt"
    done_steps, wall_before, cpu_before, transitions = 0, 0.0, 0.0, 0
    if last.exists():
        loaded, manifest = highlevel.load(last, head_sizes=heads)
        policy.load_state_dict(loaded.state_dict())
        meta = manifest["meta"]
        done_steps, wall_before, transitions = meta["steps"], meta["wall_time_s"], meta["transitions"]
        cpu_before = meta.get("cpu_time_s", 0.0)
        log(f"resuming the high level from {last} at {done_steps} steps")
        history = out / "progress.jsonl"  # updates logged but killed before their save are played again
        if history.is_file():
            lines = history.read_text().splitlines()
            history.write_text("".join(f"{x}\n" for x in lines if json.loads(x).get("steps", 0) <= done_steps))
    pool = pool_identity(own.get("refined"))
    if own.get("skills"):
        pool["own_skills"] = {key: checkpoint.file_sha256(path) for key, path in sorted(own["skills"].items())}
    rollouts = Rollouts(games, nthread=nthread)
    weights = list(weights) if weights is not None else [1.0 / len(opponents)] * len(opponents)
    if len(weights) != len(opponents) or min(weights) < 0 or sum(weights) <= 0:
        raise ValueError(f"weights {weights} for {len(opponents)} opponents")
    weights = [w / sum(weights) for w in weights]
    recent: deque[tuple[int, int, int]] = deque(maxlen=WINDOW)
    start, last_save, cpu_start = time.perf_counter(), time.perf_counter(), time.process_time()
    first = done_steps

    def save() -> dict:
        meta = {"steps": done_steps, "wall_time_s": wall_before + time.perf_counter() - start,
                "cpu_time_s": cpu_before + time.process_time() - cpu_start, "transitions": transitions,
                "opponents": opponents, "weights": weights, "reallocation": reallocation,
                **({"own": own} if own else {}),
                "win_rate": win_rate()}
        return highlevel.save(last, policy, pool, meta)

    def win_rate() -> float | None:
        w, d, l = (sum(r[i] for r in recent) for i in range(3))
        return (w + 0.5 * d) / (w + d + l) if w + d + l else None

    progress = ProgressLog(out, "high_level", steps, done=done_steps, postfix=("win_rate", "transitions"), log=log)
    updates = 0
    try:
        while done_steps < steps:
            state = {"head_sizes": list(policy.head_sizes), "weights": policy.state_dict(), **own}
            got = rollouts.collect_high_level(state, opponents, weights, rollout_steps, seed=seed + updates,
                                              reset=updates == 0, reallocation=reallocation, gamma=config.gamma)
            losses = learner.update(got["events"])
            updates += 1
            done_steps += got["env_steps"]
            transitions += len(got["events"])
            recent.append((got["wins"], got["draws"], got["losses"]))
            elapsed = time.perf_counter() - start
            summary = {"steps": done_steps, "transitions": transitions, "win_rate": win_rate(),
                       "steps_per_s": (done_steps - first) / max(elapsed, 1e-9), **losses,
                       "wall_time_s": wall_before + elapsed, "cpu_time_s": cpu_before + time.process_time() - cpu_start}
            eta = (steps - done_steps) / max(summary["steps_per_s"], 1e-9)
            progress.record(summary, done_steps, got["env_steps"], line={
                "eta_s": round(eta), "win_rate": summary["win_rate"], "transitions": transitions})
            if time.perf_counter() - last_save > checkpoint_every_s:
                save()
                last_save = time.perf_counter()
    finally:
        progress.close()
        manifest = save()
    return {"checkpoint": str(last), "steps": done_steps, "transitions": transitions, "win_rate": win_rate(),
            "wall_time_s": round(manifest["meta"]["wall_time_s"], 1),
            "steps_per_s": round((done_steps - first) / max(time.perf_counter() - start, 1e-9), 1)}
