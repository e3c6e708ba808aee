"""The win-rate matrix route: counts merged from both seatings, draws as half, Wilson intervals,
the antisymmetric payoff, the PNG heatmap, and a cache that a new result or member invalidates."""

from __future__ import annotations

import math
import struct
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from api.matrices import VERSION_FRESH_S, MatrixCache
from api.metrics import Metrics
from api.schemas import MAX_MATRIX_POLICIES
from league.store.db import write_session
from league.store.registry import add_member, create_population, register_policy
from league.store.results import Side, record_result

Z = 1.959963984540054


def wilson(successes: float, n: int) -> tuple[float, float]:
    p = successes / n
    denom = 1 + Z**2 / n
    centre = (p + Z**2 / (2 * n)) / denom
    half = Z * math.sqrt(p * (1 - p) / n + Z**2 / (4 * n**2)) / denom
    return centre - half, centre + half


def png_size(body: bytes) -> tuple[int, int]:
    assert body[:8] == b"\x89PNG\r\n\x1a\n"
    assert body[12:16] == b"IHDR"
    return struct.unpack(">II", body[16:24])


def test_population_matrix_merges_both_seatings_with_draws_as_half(client, league):
    hl0, hl1, hl2 = league.hl
    m = client.get(f"/populations/{league.stage2}/matrix").json()
    assert m["policy_ids"] == [hl0, hl1, hl2] and m["policy_names"] == ["hl-0", "hl-1", "hl-2"]
    # hl-0 v hl-1 was 7/1/2 and hl-1 v hl-0 was 3/0/7: from hl-0's side 14 wins, 1 draw, 5 losses.
    assert (m["wins"][0][1], m["draws"][0][1], m["losses"][0][1], m["episodes"][0][1]) == (14, 1, 5, 20)
    assert (m["wins"][1][0], m["losses"][1][0]) == (5, 14)
    assert m["win_rates"][0][1] == pytest.approx(14.5 / 20) and m["win_rates"][1][0] == pytest.approx(5.5 / 20)
    assert m["win_rates"][0][2] == pytest.approx(0.3) and m["win_rates"][2][0] == pytest.approx(0.7)
    assert m["win_rates"][1][2] is None and m["payoff"][1][2] is None
    assert m["unplayed"] == [[hl1, hl2]]
    assert [m["win_rates"][k][k] for k in range(3)] == [0.5, 0.5, 0.5]


def test_payoff_is_two_w_minus_one_and_antisymmetric(client, league):
    m = client.get(f"/populations/{league.stage2}/matrix").json()
    for i in range(3):
        for j in range(3):
            if m["win_rates"][i][j] is not None:
                assert m["payoff"][i][j] == pytest.approx(2 * m["win_rates"][i][j] - 1, abs=1e-6)
                assert m["payoff"][i][j] == pytest.approx(-m["payoff"][j][i], abs=1e-6)


def test_cells_carry_a_95_percent_wilson_interval(client, league):
    m = client.get(f"/populations/{league.stage2}/matrix").json()
    low, high = wilson(14.5, 20)
    assert (low, high) == pytest.approx((0.50589, 0.87161), abs=1e-5)
    assert (m["ci_low"][0][1], m["ci_high"][0][1]) == pytest.approx((low, high), abs=1e-6)
    assert m["ci_low"][0][1] < m["win_rates"][0][1] < m["ci_high"][0][1]
    assert (m["ci_low"][1][2], m["ci_high"][1][2]) == (0.0, 1.0)  # never played: no information
    # beside it the decisive rate, draws left out: 14 wins, 5 losses, 1 draw
    assert m["decisive_rates"][0][1] == pytest.approx(14 / 19, abs=1e-6)
    assert (m["decisive_ci_low"][0][1], m["decisive_ci_high"][0][1]) == pytest.approx(wilson(14, 19), abs=1e-6)
    assert m["decisive_rates"][1][2] is None


def test_an_explicit_policy_list_is_answered_in_ascending_id_order(client, league):
    hl0, _, hl2 = league.hl
    m = client.get("/matrix", params={"policy_ids": [hl2, hl0]}).json()
    assert m["policy_ids"] == [hl0, hl2] and m["policy_names"] == ["hl-0", "hl-2"]
    assert m["win_rates"] == [[0.5, pytest.approx(0.3)], [pytest.approx(0.7), 0.5]]


def test_every_order_and_repetition_of_a_list_is_one_cached_matrix(client, league):
    """The cache key is the sorted set of ids: permutations cannot make a render each."""
    hl0, hl1, hl2 = league.hl
    orders = [[hl0, hl1, hl2], [hl2, hl0, hl1], [hl1, hl2, hl0, hl1], [hl2, hl2, hl1, hl0]]
    bodies = {client.get("/matrix", params={"policy_ids": order}).content for order in orders}
    assert len(bodies) == 1
    assert _cache_counts(client) == {"hit": len(orders) - 1, "miss": 1}


def test_a_population_over_the_matrix_cap_is_refused_naming_it(client, engine, league):
    with write_session(engine) as session:
        population = create_population(session, league.run_id, "crowd", "fsp").id
        for k in range(MAX_MATRIX_POLICIES + 1):
            add_member(session, population, register_policy(session, league.run_id, f"crowd-{k}", "flat").id)
    for suffix in ("matrix", "matrix.png"):
        response = client.get(f"/populations/{population}/{suffix}")
        assert response.status_code == 422
        message = response.json()["message"]
        assert f"{MAX_MATRIX_POLICIES + 1} members" in message and f"at most {MAX_MATRIX_POLICIES}" in message


def test_explicit_list_with_an_unknown_id_is_404_naming_it(client, league):
    response = client.get("/matrix", params={"policy_ids": [league.hl[0], 4242]})
    assert response.status_code == 404 and "4242" in response.json()["detail"]


def test_too_many_policies_is_refused(client, league):
    response = client.get("/matrix", params={"policy_ids": list(range(1, MAX_MATRIX_POLICIES + 2))})
    assert response.status_code == 422 and "policy_ids" in response.json()["message"]


@pytest.mark.parametrize("path", ["/populations/{stage2}/matrix.png", "/matrix.png?policy_ids={hl0}&policy_ids={hl1}"])
def test_heatmap_is_a_png(client, league, path):
    response = client.get(path.format(stage2=league.stage2, hl0=league.hl[0], hl1=league.hl[1]))
    assert response.status_code == 200 and response.headers["content-type"] == "image/png"
    width, height = png_size(response.content)
    assert width > 200 and height > 200


def _cache_counts(client) -> dict[str, float]:
    lines = client.get("/metrics").text.splitlines()
    return {
        outcome: float(line.split()[-1])
        for outcome in ("hit", "miss")
        for line in lines
        if line.startswith(f'hcsp_matrix_cache_total{{outcome="{outcome}"}}')
    }


def test_a_new_result_invalidates_the_cached_matrix(client, engine, league):
    _, hl1, hl2 = league.hl
    path = f"/populations/{league.stage2}/matrix"
    before = client.get(path).json()
    assert client.get(path).json() == before
    assert _cache_counts(client) == {"hit": 1, "miss": 1}
    assert record_result(engine, Side(hl1), Side(hl2), seed=50, wins=6, draws=0, losses=4, key="late")
    time.sleep(VERSION_FRESH_S)  # a result shows once the version read before it is this old
    after = client.get(path).json()
    assert after["win_rates"][1][2] == pytest.approx(0.6)
    assert after["last_result_id"] > before["last_result_id"]
    assert after["unplayed"] == []
    assert _cache_counts(client) == {"hit": 1, "miss": 2}


def test_a_new_member_invalidates_the_population_matrix(client, engine, league):
    path = f"/populations/{league.fsp}/matrix"
    assert len(client.get(path).json()["policy_ids"]) == 2
    with write_session(engine) as session:
        add_member(session, league.fsp, league.hl[2])
    time.sleep(VERSION_FRESH_S)  # a change shows once the version read before it is this old
    assert client.get(path).json()["policy_ids"] == list(league.hl)


def test_requests_that_miss_together_render_once(engine, league):
    cache = MatrixCache(engine, Metrics())
    renders = []
    start = threading.Barrier(8)

    def render() -> bytes:
        renders.append(1)
        time.sleep(0.2)
        return b"matrix"

    def request() -> bytes:
        start.wait()
        return cache.get("key", render)

    with ThreadPoolExecutor(8) as pool:
        answers = list(pool.map(lambda _: request(), range(8)))
    assert answers == [b"matrix"] * 8 and len(renders) == 1
    assert record_result(engine, Side(league.hl[1]), Side(league.hl[2]), seed=51, wins=1, draws=0, losses=0, key="x")
    cache.get("key", render)
    assert len(renders) == 2


def test_while_a_matrix_is_rederived_other_requests_get_the_previous_one(engine, league):
    cache = MatrixCache(engine, Metrics())
    assert cache.get("key", lambda: b"old") == b"old"
    assert record_result(engine, Side(league.hl[1]), Side(league.hl[2]), seed=52, wins=1, draws=0, losses=0, key="y")
    rendering, release = threading.Event(), threading.Event()

    def slow_render() -> bytes:
        rendering.set()
        release.wait(10)
        return b"new"

    with ThreadPoolExecutor(1) as pool:
        fresh = pool.submit(cache.get, "key", slow_render)
        assert rendering.wait(10)
        assert cache.get("key", lambda: b"not while another render runs") == b"old"
        release.set()
        assert fresh.result() == b"new"
    assert cache.get("key", lambda: b"not again") == b"new"


def test_a_render_does_not_wait_for_another_keys_render(engine, league):
    cache = MatrixCache(engine, Metrics())
    rendering, release = threading.Event(), threading.Event()

    def slow_render() -> bytes:
        rendering.set()
        release.wait(30)
        return b"slow"

    with ThreadPoolExecutor(2) as pool:
        slow = pool.submit(cache.get, "slow key", slow_render)
        assert rendering.wait(10)
        other = pool.submit(cache.get, "other key", lambda: b"other")
        try:
            assert other.result(timeout=20) == b"other" and not slow.done()
        finally:
            release.set()
        assert slow.result() == b"slow"


def test_an_entry_is_rederived_once_it_is_too_old_where_results_can_commit_out_of_id_order(engine, league,
                                                                                            monkeypatch):
    cache = MatrixCache(engine, Metrics())
    assert cache.get("key", lambda: b"first") == b"first"
    assert cache.get("key", lambda: b"second") == b"first"
    monkeypatch.setattr("api.matrices.MAX_AGE_S", 0.0)
    # PostgreSQL: a result can become visible after one with a larger id; SQLite: never
    expected = b"first" if engine.dialect.name == "sqlite" else b"third"
    assert cache.get("key", lambda: b"third") == expected


def test_kept_counts_add_only_the_results_recorded_since_and_match_a_full_read(engine, league, monkeypatch):
    from league.evaluation.matrix import load_counts
    from league.store.db import read_session

    cache = MatrixCache(engine, Metrics())
    ids = list(league.hl)
    with read_session(engine) as session:
        first, upto = cache.counts(session, ids)
    reads = []
    original = load_counts

    def counted(session, policy_ids, after_id=0, upto_id=None):
        reads.append(after_id)
        return original(session, policy_ids, after_id, upto_id)

    monkeypatch.setattr("api.matrices.load_counts", counted)
    _, hl1, hl2 = league.hl
    record_result(engine, Side(hl1), Side(hl2), seed=70, wins=5, draws=2, losses=3, key="since-1")
    record_result(engine, Side(hl2), Side(hl1), seed=71, wins=1, draws=0, losses=9, key="since-2")
    with read_session(engine) as session:
        kept, newest = cache.counts(session, ids)
        full = original(session, ids)
    assert reads == [upto] and newest > upto  # only what came after the kept counts was read
    for name in ("wins", "draws", "losses"):
        assert (getattr(kept, name) == getattr(full, name)).all()
    assert kept.wins[1, 2] == first.wins[1, 2] + 5 + 9 and kept.losses[2, 1] == kept.wins[1, 2]
    monkeypatch.setattr("api.matrices.MAX_AGE_S", 0.0)
    with read_session(engine) as session:
        cache.counts(session, ids)
    if engine.dialect.name != "sqlite":
        assert reads[-1] == 0  # too old, where results can commit out of id order: read in full again


def test_a_current_matrix_is_answered_without_reading_the_database(engine, league, monkeypatch):
    monkeypatch.setattr("api.matrices.VERSION_FRESH_S", 600.0)  # however slow this machine is
    cache = MatrixCache(engine, Metrics())
    key = cache.population_key(league.stage2, "json")
    assert cache.peek(key) is None  # nothing read yet
    body = cache.population(league.stage2, "json")
    assert cache.peek(key) == body  # the version was just read: answered from memory
    monkeypatch.setattr("api.matrices.VERSION_FRESH_S", 0.0)
    assert cache.peek(key) is None  # no longer fresh: `get` reads the version again


def test_names_with_math_markup_draw_as_text_in_the_heatmap(client, engine, league):
    with write_session(engine) as session:
        population = create_population(session, league.run_id, "$x^{$ population", "fsp")
        for name in ("$x^{$", "$" + "{" * 190 + "$", r"\frac{$"):  # names hold at most 200 characters
            add_member(session, population.id, register_policy(session, league.run_id, name, "flat").id)
    answer = client.get(f"/populations/{population.id}/matrix.png")
    assert answer.status_code == 200 and answer.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_matrix_json_is_the_documented_model_with_null_for_unplayed_cells():
    import json

    import numpy as np

    from api.matrices import matrix_json
    from api.schemas import MatrixOut
    from league.evaluation.matrix import MatchCounts

    wins = np.array([[0, 3, 0], [1, 0, 2], [0, 1, 0]])
    counts = MatchCounts((4, 5, 6), wins, np.zeros((3, 3), dtype=np.int64), wins.T.copy())
    body = matrix_json(counts, ["a", "b", "c"], 9)
    model = MatrixOut.model_validate_json(body)  # every field of the schema, of its type
    assert json.loads(body) == json.loads(model.model_dump_json())
    assert model.win_rates[0][2] is None and [list(pair) for pair in model.unplayed] == [[4, 6]]
    assert model.win_rates[0][1] == pytest.approx(0.75) and model.episodes[0][1] == 4
