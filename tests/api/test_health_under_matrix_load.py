"""/health answers at once while matrix renders queue, through a real server on 127.0.0.1 and a
real HTTP client: the renders run on the matrix cache's own threads (``render_limiter``), so a
queue of them holds none of the threads the other routes are answered on."""

from __future__ import annotations

import itertools
import random
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx

from api import matrices
from api.app import create_app
from api.matrices import RENDER_THREADS, render_limiter
from league.store.db import write_session
from league.store.registry import register_policy
from tests.api.conftest import serving

REQUESTS = 60  # concurrent matrix requests, each for its own set of policies (so its own render)
RENDER_S = 30.0  # how long a render takes, unless the test lets it finish sooner
HEALTH_BOUND_S = 2.0  # generous: /health answers in milliseconds when nothing queues it


def queued_renders() -> int:
    """Matrix requests waiting for a render thread (0 before any request made the limiter)."""
    return render_limiter().statistics().tasks_waiting if render_limiter.cache_info().currsize else 0


def test_health_answers_while_matrix_renders_are_queued(engine, league, monkeypatch):
    with write_session(engine) as session:
        extra = [register_policy(session, league.run_id, f"crowd-{k}", "flat").id for k in range(6)]
    ids = [*league.hl, *extra]
    rng = random.Random(0)
    # 60 different sets of three, each asked in a shuffled order: 60 cache keys, 60 renders
    sets = [rng.sample(trio, len(trio)) for trio in itertools.islice(itertools.combinations(ids, 3), REQUESTS)]
    assert len({tuple(sorted(s)) for s in sets}) == REQUESTS

    # A slow render, as a league of many results makes one: reading the counts holds its thread
    # (and its database session) for RENDER_S seconds, or until the test lets it go.
    load_counts = matrices.load_counts
    release = threading.Event()
    lock = threading.Lock()
    in_flight, most = 0, 0

    def slow_load_counts(session, policy_ids, after_id=0, upto_id=None):
        nonlocal in_flight, most
        with lock:
            in_flight += 1
            most = max(most, in_flight)
        try:
            release.wait(RENDER_S)
            return load_counts(session, policy_ids, after_id, upto_id)
        finally:
            with lock:
                in_flight -= 1

    monkeypatch.setattr(matrices, "load_counts", slow_load_counts)

    with serving(create_app(engine, token="")) as url, ThreadPoolExecutor(REQUESTS) as pool:
        answers = [pool.submit(httpx.get, f"{url}/matrix", params={"policy_ids": s}, timeout=120) for s in sets]
        try:
            # every request at the server: RENDER_THREADS rendering, the rest queued for a thread
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not (
                    in_flight == RENDER_THREADS and queued_renders() == REQUESTS - RENDER_THREADS):
                time.sleep(0.05)
            waits = []
            for _ in range(5):
                start = time.monotonic()
                health = httpx.get(f"{url}/health", timeout=60)
                waits.append(time.monotonic() - start)
                assert health.status_code == 200 and health.json()["status"] == "ok", health.text
            during = {"in flight": in_flight, "queued": queued_renders(),
                      "answered": sum(a.done() for a in answers)}
        finally:
            release.set()
        responses = [a.result() for a in answers]

    assert max(waits) < HEALTH_BOUND_S, (waits, during)
    # ... and the renders were all still pending while /health answered
    assert during == {"in flight": RENDER_THREADS, "queued": REQUESTS - RENDER_THREADS, "answered": 0}, during
    assert most == RENDER_THREADS  # never more renders at once than the matrix threads
    for s, response in zip(sets, responses, strict=True):
        assert response.status_code == 200, response.text
        assert response.json()["policy_ids"] == sorted(s)
