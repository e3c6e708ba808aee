"""`hcsp bench replay`: game stepping with and without MCAP logging at a rate, in one run."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from sim.bench import compare
from sim.game import VolleyballGame
from workers.replay import EpisodeRecorder

DEFAULT_RATE = 0.02  # the rollout default: one episode in fifty is logged


def bench_replay(batch: int = 256, rate: float | None = None, seconds: float = 6.0, seed: int = 0) -> dict:
    rate = DEFAULT_RATE if rate is None else rate
    nthread = os.cpu_count() or 1
    plain, logged = VolleyballGame(batch, seed=seed, nthread=nthread), VolleyballGame(batch, seed=seed, nthread=nthread)
    plain.reset(), logged.reset()
    rng = np.random.default_rng(seed)
    actions = np.clip(plain.spec.drone.hover_action + 0.05 * rng.standard_normal((batch, 6, 4)), -1, 1)
    files: list[Path] = []
    with tempfile.TemporaryDirectory() as out:
        recorder = EpisodeRecorder(logged, out, rate=rate, seed=seed)

        def with_logging() -> None:
            files.extend(path for path, _ in recorder.step(logged.step(actions), actions))

        raw, ours = compare(lambda: plain.step(actions), with_logging, seconds)
        files.extend(path for path, _ in recorder.close())
        size = sum(p.stat().st_size for p in files)
        # simulated time in the logged files: control steps logged x 20 ms
        from workers.replay_read import read_replay

        minutes = sum(read_replay(p).times_s.size for p in files) * plain.spec.physics.control_dt / 60.0
    plain.close(), logged.close()
    return {
        "batch": batch,
        "rate": rate,
        "steps_per_s_without": round(batch * raw, 1),
        "steps_per_s_with": round(batch * ours, 1),
        "overhead": round(1.0 - ours / raw, 4),
        "files": len(files),
        "bytes_per_simulated_minute": round(size / minutes) if minutes else None,
    }
