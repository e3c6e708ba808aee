"""`hcsp bench rollout`: environment steps per second with 1 and with 2 RolloutWorkers.

Each worker has one CPU and one MuJoCo thread and collects training data for ``steps`` control
steps over ``games`` games per call: flat PPO data (the flat policy's sampling included), or with
``high_level`` Stage II's event transitions in the live game (both teams' skills inferred). The
workers are made and warmed up first (process start, first calls, skill loading, the object
store), then measured in interleaved rounds (a call of the first worker alone, then a call of
each of the first two at once, and so on: the same warm processes), so that load on a shared
machine falls on both alike; the median round is reported. The waiting fraction is
1 - (time inside collect) / (wall time), per worker, summed over the rounds.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from workers.raylocal import connect


def bench_rollout(games: int = 16, steps: int = 64, rounds: int = 8, counts: tuple[int, ...] = (1, 2),
                  high_level: bool = False) -> dict:
    connect(num_cpus=max(counts))
    import ray

    from workers.config import PPOConfig
    from workers.flat import new_policy, state_of
    from workers.highlevel import HighLevelPolicy
    from workers.rollout_worker import remote_worker

    if high_level:
        policy = HighLevelPolicy()
        learner = ray.put({"head_sizes": list(policy.head_sizes), "weights": policy.state_dict()})
        opponents, weights = [{"kind": "random"}], [1.0]
    else:
        ppo = PPOConfig()
        learner, opponents, weights = ray.put(state_of(new_policy(0, ppo), ppo)), ray.put([]), []

    def call(worker: Any, k: int, n: int, reset: bool) -> Any:
        if high_level:
            return worker.collect_high_level.remote(learner, opponents, weights, n, k, reset)
        return worker.collect.remote(learner, opponents, weights, n, k, reset)

    worker_class = remote_worker(1)
    pool = [worker_class.remote(games, nthread=1) for _ in range(max(counts))]
    ray.get([call(w, k, 8, True) for k, w in enumerate(pool)])  # warm up: first calls, skill loading,
    ray.get([call(w, k, steps, False) for k, w in enumerate(pool)])  # then one full-length call each
    rates: dict[int, list[float]] = {n: [] for n in counts}
    busy: dict[int, list[float]] = {n: [0.0] * n for n in counts}
    walls: dict[int, float] = {n: 0.0 for n in counts}
    env_steps: dict[int, int] = {n: 0 for n in counts}
    for _ in range(rounds):
        for n in counts:  # the first n workers of the same warm processes
            workers = pool[:n]
            before = ray.get([w.load.remote() for w in workers])
            start = time.perf_counter()
            ray.get([call(w, k, steps, False) for k, w in enumerate(workers)])
            wall = time.perf_counter() - start
            after = ray.get([w.load.remote() for w in workers])
            done = sum(a["steps"] - b["steps"] for a, b in zip(after, before, strict=True))
            rates[n].append(done / wall)
            env_steps[n] += done
            walls[n] += wall
            for i, (a, b) in enumerate(zip(after, before, strict=True)):
                busy[n][i] += a["busy_s"] - b["busy_s"]
    for w in pool:
        ray.kill(w)
    results = {str(n): {"env_steps": env_steps[n], "wall_s": round(walls[n], 3),
                        "env_steps_per_s": round(float(np.median(rates[n])), 1),
                        "env_steps_per_s_per_worker": round(float(np.median(rates[n])) / n, 1),
                        "waiting_fraction": [round(1 - b / walls[n], 4) for b in busy[n]]} for n in counts}
    one, two = results[str(counts[0])], results[str(counts[-1])]
    return {
        "collect": "high_level" if high_level else "flat",
        "games_per_worker": games, "steps_per_call": steps, "rounds": rounds,
        "mujoco_threads_per_worker": 1, "cpus": os.cpu_count(), "load_average": list(os.getloadavg()),
        "workers": results,
        "speedup": round(two["env_steps_per_s"] / one["env_steps_per_s"], 3),
        "target_speedup": 1.7,
    }
