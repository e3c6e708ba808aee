"""`hcsp bench rollout` on the session's Ray: the figures it reports add up (no timing checks)."""

from __future__ import annotations

import pytest

from workers.bench_rollout import bench_rollout


@pytest.mark.usefixtures("ray_cluster")
def test_bench_rollout_reports_steps_speedup_and_waiting():
    report = bench_rollout(games=2, steps=4, rounds=1)
    one, two = report["workers"]["1"], report["workers"]["2"]
    assert one["env_steps"] == 2 * 4 and two["env_steps"] == 2 * 2 * 4
    assert len(one["waiting_fraction"]) == 1 and len(two["waiting_fraction"]) == 2
    assert all(0.0 <= w < 1.0 for w in one["waiting_fraction"] + two["waiting_fraction"])
    assert report["speedup"] == pytest.approx(two["env_steps_per_s"] / one["env_steps_per_s"], rel=1e-2)
