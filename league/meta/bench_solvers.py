"""`hcsp bench solvers`: seconds per solve and exploitability of the Nash meta-solvers on random
antisymmetric payoff matrices (the upper triangle uniform in [-1, 1])."""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.optimize import linprog

from league.meta.solvers import SOLVERS, exploitability

SIZES = (10, 50, 100, 200, 500)
BENCH_SOLVERS = ("psro_nash", "maxent_nash")
# The targets, at n = 200: seconds per solve, and exploitability at every size.
TARGET_SECONDS_AT_200 = {"psro_nash": 0.050, "maxent_nash": 0.100}
TARGET_EXPLOITABILITY = 1e-6


def random_antisymmetric(n: int, rng: np.random.Generator) -> np.ndarray:
    upper = np.triu(rng.uniform(-1.0, 1.0, (n, n)), 1)
    return upper - upper.T


def bench_solvers(sizes: Sequence[int] = SIZES, repeats: int = 5, seed: int = 0) -> dict[str, Any]:
    """Median seconds over ``repeats`` matrices per size (after one warm-up solve), and the
    worst exploitability seen."""
    rng = np.random.default_rng(seed)
    SOLVERS["maxent_nash"](random_antisymmetric(10, rng))
    rows = []
    for n in sizes:
        games = [random_antisymmetric(n, rng) for _ in range(repeats)]
        row: dict[str, Any] = {"n": n}
        for name in BENCH_SOLVERS:
            seconds, worst = [], 0.0
            for game in games:
                start = time.perf_counter()
                dist = SOLVERS[name](game)
                seconds.append(time.perf_counter() - start)
                worst = max(worst, exploitability(game, dist))
            row[name] = {"seconds": float(np.median(seconds)), "max_exploitability": worst}
        row["highs_lp_seconds"] = float(np.median([_time_highs_lp(game) for game in games]))
        row["psro_nash_speedup_over_highs_lp"] = row["highs_lp_seconds"] / row["psro_nash"]["seconds"]
        row["support_size_median"] = int(np.median([np.count_nonzero(SOLVERS["psro_nash"](g)) for g in games]))
        rows.append(row)
    checks = {
        f"{name}_n200_seconds_under_{limit}": row[name]["seconds"] < limit
        for row in rows
        if row["n"] == 200
        for name, limit in TARGET_SECONDS_AT_200.items()
    }
    checks[f"exploitability_under_{TARGET_EXPLOITABILITY}"] = all(
        row[name]["max_exploitability"] < TARGET_EXPLOITABILITY for row in rows for name in BENCH_SOLVERS
    )
    return {
        "bench": "solvers",
        "baseline": "highs_lp: the plain Nash LP (minimise v s.t. payoff @ p <= v) in scipy HiGHS",
        "repeats": repeats,
        "seed": seed,
        "machine": {"cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine()},
        "results": rows,
        "targets": checks,
        "targets_met": all(checks.values()),
    }


def _time_highs_lp(payoff: np.ndarray) -> float:
    n = len(payoff)
    start = time.perf_counter()
    linprog(
        np.append(np.zeros(n), 1.0),
        A_ub=np.hstack([payoff, -np.ones((n, 1))]),
        b_ub=np.zeros(n),
        A_eq=np.append(np.ones(n), 0.0)[None, :],
        b_eq=[1.0],
        bounds=[(0, None)] * n + [(None, None)],
        method="highs",
    )
    return time.perf_counter() - start
