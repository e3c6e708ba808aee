"""`hcsp bench api`: a seeded database, one uvicorn worker in a subprocess, and load from other
processes against the win-rate matrix route and a list route; then each again while results are
being recorded (each one invalidates the cached matrix, as a training run's do), each beside a
client probing `/health` 50 times a second."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import sqlalchemy as sa

from api.auth import TOKEN_ENV
from league.store.db import open_database, write_session
from league.store.models import MatchResult
from league.store.registry import add_member, create_population, create_run, record_meta_strategy, register_policy
from league.store.results import Side, record_result

TARGET_RPS = 300
TARGET_P99_MS = 50
STARTUP_TIMEOUT_S = 60
EPISODES_PER_RESULT = 20
INSERT_CHUNK = 10_000
RECORD_INTERVAL_S = 0.5
LIST_PATH = "/policies?limit=50"
HEALTH_PROBES_PER_S = 50.0  # the /health client beside the load: a probe every 20 ms
TARGETED_UNDER_WRITES = ("matrix_while_recording", "health_beside_matrix_while_recording")
MAX_RESULTS = 10_000_000  # seeded results: about 1 GB of SQLite at most
MAX_CLIENTS = 64  # client threads of the load generator


def seed(url: str, policies: int, results: int, rng_seed: int = 0) -> tuple[int, list[int]]:
    """A run with ``policies`` high-level policies in one population and ``results`` random
    policy-vs-policy results; returns the population id and the policy ids. The results are bulk-inserted (one
    executemany per chunk) rather than recorded one transaction each: this is a load fixture."""
    engine = open_database(url)
    with write_session(engine) as session:
        run = create_run(session, "bench-api")
        population = create_population(session, run.id, "bench population", "psro_nash")
        ids = []
        for k in range(policies):
            ids.append(register_policy(session, run.id, f"hl-{k}", "high_level", stage=2).id)
            add_member(session, population.id, ids[-1])
        record_meta_strategy(session, population.id, 0, "psro_nash", np.full(policies, 1.0 / policies))
        run_id, population_id = run.id, population.id
    rng = np.random.default_rng(rng_seed)
    side_a = rng.integers(0, policies, results)
    side_b = (side_a + rng.integers(1, policies, results)) % policies  # never a policy against itself
    wins = rng.integers(0, EPISODES_PER_RESULT + 1, results)
    draws = rng.integers(0, EPISODES_PER_RESULT - wins + 1)
    for start in range(0, results, INSERT_CHUNK):
        rows = [
            {
                "run_id": run_id,
                "idempotency_key": f"bench:{k}",
                "side_a_policy_id": ids[side_a[k]],
                "side_b_policy_id": ids[side_b[k]],
                "seed": k,
                "episodes": EPISODES_PER_RESULT,
                "wins": int(wins[k]),
                "draws": int(draws[k]),
                "losses": int(EPISODES_PER_RESULT - wins[k] - draws[k]),
                "fault_counts": {},
            }
            for k in range(start, min(start + INSERT_CHUNK, results))
        ]
        with write_session(engine) as session:
            session.execute(sa.insert(MatchResult), rows)
    engine.dispose()
    return population_id, ids


def _record_while(url: str, policy_ids: list[int], stop: threading.Event) -> int:
    """Record a result every ``RECORD_INTERVAL_S`` (as a training run does) until ``stop``;
    each one invalidates the cached matrix. Returns how many were recorded."""
    engine = open_database(url)
    recorded = 0
    while not stop.wait(RECORD_INTERVAL_S):
        a, b = policy_ids[recorded % len(policy_ids)], policy_ids[(recorded + 1) % len(policy_ids)]
        record_result(engine, Side(a), Side(b), seed=recorded, wins=3, draws=1, losses=2, key=f"bench-live:{recorded}")
        recorded += 1
    engine.dispose()
    return recorded


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _wait_healthy(base_url: str, server: subprocess.Popen) -> None:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise RuntimeError(f"the API server exited with status {server.returncode} before it was healthy")
        try:
            with urllib.request.urlopen(f"{base_url}/health", timeout=1) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"the API server did not answer {base_url}/health within {STARTUP_TIMEOUT_S} s")


def _timed_get(url: str) -> float:
    start = time.perf_counter()
    with urllib.request.urlopen(url, timeout=60) as response:
        response.read()
    return (time.perf_counter() - start) * 1000


Route = tuple[str, int, float | None]  # path, clients, each client's requests a second (None: as fast as answered)


def _loads(base_url: str, routes: dict[str, Route], seconds: float) -> dict[str, dict[str, Any]]:
    """Each route's figures under its clients (each at most ``rate`` requests a second, when not
    None), all routes loaded at once, each from its own process."""
    running = {
        name: subprocess.Popen(
            [sys.executable, "-m", "api.loadgen", base_url, path, "--clients", str(clients), "--seconds", str(seconds),
             *([] if rate is None else ["--rate", str(rate)])],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, (path, clients, rate) in routes.items()
    }
    figures = {}
    for name, process in running.items():
        out, err = process.communicate(timeout=seconds + 120)
        if process.returncode != 0:
            raise RuntimeError(f"the load generator for {routes[name][0]} exited {process.returncode}: {err[-500:]}")
        figures[name] = {"path": routes[name][0], "clients": routes[name][1], **json.loads(out)}
    return figures


def _load(base_url: str, path: str, clients: int, seconds: float) -> dict[str, Any]:
    return _loads(base_url, {"route": (path, clients, None)}, seconds)["route"]


def bench_api(policies: int, results: int, clients: int, seconds: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="hcsp-bench-api-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'league.db'}"
        began = time.perf_counter()
        population_id, policy_ids = seed(url, policies, results)
        seed_s = time.perf_counter() - began
        port = _free_port()
        base_url = f"http://127.0.0.1:{port}"
        env = {k: v for k, v in os.environ.items() if k != TOKEN_ENV}
        server = subprocess.Popen(
            [sys.executable, "-m", "league.cli", "api", "--db", url, "--port", str(port), "--log-level", "warning"],
            env=env,
            stdout=subprocess.DEVNULL,
        )
        try:
            _wait_healthy(base_url, server)
            matrix_path = f"/populations/{population_id}/matrix"
            first_ms = _timed_get(base_url + matrix_path)
            routes = {"matrix": matrix_path, "policies_list": LIST_PATH}
            loads = {name: _load(base_url, path, clients, seconds) for name, path in routes.items()}
            stop = threading.Event()
            with ThreadPoolExecutor(1) as pool:
                recording = pool.submit(_record_while, url, policy_ids, stop)
                try:
                    for name, path in routes.items():
                        live = _loads(base_url, {"route": (path, clients, None),
                                                 "health": ("/health", 1, HEALTH_PROBES_PER_S)}, seconds)
                        loads[f"{name}_while_recording"] = live["route"]
                        loads[f"health_beside_{name}_while_recording"] = live["health"]
                finally:
                    stop.set()
            recorded = recording.result()
        finally:
            server.terminate()
            server.wait(timeout=30)
    matrix = loads["matrix"]
    # the targets: the matrix route, alone and while results are recorded, and /health beside it
    targeted = [matrix, *(loads[name] for name in TARGETED_UNDER_WRITES)]
    return {
        "policies": policies,
        "results": results,
        "clients": clients,
        "seconds_per_route": seconds,
        "workers": 1,
        "seed_s": round(seed_s, 2),
        "matrix_first_request_ms": round(first_ms, 1),
        "results_recorded_under_load": recorded,
        "routes": loads,
        "targets": {"matrix_requests_per_s": TARGET_RPS,
                    "p99_ms": {name: TARGET_P99_MS for name in ("matrix", *TARGETED_UNDER_WRITES)}},
        "meets_targets": matrix["requests_per_s"] >= TARGET_RPS
        and all(f["p99_ms"] <= TARGET_P99_MS and f["errors"] == 0 for f in targeted),
    }
