"""Derived win-rate matrices for the API, as JSON bytes and PNG heatmaps, cached until the data
they derive from changes. The mathematics is ``league.evaluation.matrix``'s; this module renders and caches."""

from __future__ import annotations

import itertools
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass
from functools import cache

import anyio
import numpy as np
import orjson
import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.orm import Session

from api.metrics import Metrics
from api.schemas import MAX_MATRIX_POLICIES
from league.evaluation.matrix import MatchCounts, load_counts
from league.meta.heatmap import render_heatmap
from league.store.db import read_session
from league.store.errors import UserError
from league.store.models import MatchResult, Policy, PopulationMember
from league.store.registry import get_policies, get_population, member_ids

CACHE_ENTRIES = 64
# A data version read this recently stands for the data now: a request within it is answered from
# the cache on the event loop, with no thread and no query (so a result shows within this long).
VERSION_FRESH_S = 0.02
# On PostgreSQL a result can commit after one with a larger id, which the version below (and
# counts kept up to an id) would not notice; so there an entry is also re-derived once it is this
# old. SQLite commits one writer at a time, so its results become visible in id order.
MAX_AGE_S = 10.0
DECIMALS = 6  # win rates and interval bounds to 1e-6: the counts alongside are exact
RENDER_THREADS = 4  # matrix work runs on these, never on the threads that answer other routes

DataVersion = tuple[int, int, int]

# Results are only ever added (a new one has a larger id) and go away only with their run's
# policies; members are only ever appended. So (newest result id, policies, members) changes
# whenever anything a matrix derives from does, and costs three index look-ups, not a count of
# the results.
_DATA_VERSION = sa.select(
    sa.select(sa.func.max(MatchResult.id)).scalar_subquery(),
    sa.select(sa.func.count()).select_from(Policy).scalar_subquery(),
    sa.select(sa.func.count()).select_from(PopulationMember).scalar_subquery(),
)


def data_version(connection: Connection) -> DataVersion:
    newest, policies, members = connection.execute(_DATA_VERSION).one()
    return int(newest or 0), int(policies), int(members)


def matrix_json(counts: MatchCounts, names: Sequence[str], last_result_id: int) -> bytes:
    """The matrix as `MatrixOut`'s JSON (a test checks that the two agree), written straight from
    its arrays (a never-played cell's NaN is null): a new result costs a render, and this one takes
    a few milliseconds where building the model took several times as long."""
    low, high = counts.intervals()
    decisive_low, decisive_high = counts.decisive_intervals()

    def rounded(matrix: np.ndarray) -> np.ndarray:
        return np.round(matrix, DECIMALS)

    body = {
        "policy_ids": list(counts.policy_ids),
        "policy_names": list(names),
        "last_result_id": last_result_id,
        "win_rates": rounded(counts.win_rates()),
        "payoff": rounded(counts.payoff()),
        "wins": counts.wins,
        "draws": counts.draws,
        "losses": counts.losses,
        "episodes": counts.episodes,
        "ci_low": rounded(low),
        "ci_high": rounded(high),
        "decisive_rates": rounded(counts.decisive_rates()),
        "decisive_ci_low": rounded(decisive_low),
        "decisive_ci_high": rounded(decisive_high),
        "unplayed": counts.unplayed(),
    }
    return orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY)


@cache
def render_limiter() -> anyio.CapacityLimiter:
    """The threads matrix routes run on (``anyio.to_thread.run_sync(..., limiter=...)``): a
    request queued for one waits without holding a thread."""
    return anyio.CapacityLimiter(RENDER_THREADS)


def canonical_ids(policy_ids: Sequence[int]) -> tuple[int, ...]:
    """The policies of a matrix as its cache key and its order: sorted, each once."""
    return tuple(sorted(set(policy_ids)))


class _Flight:
    """The lock of one key's render (weakly held by the cache: gone once no request holds it)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()


@dataclass(frozen=True)
class _Counts:
    counts: MatchCounts
    upto: int  # the newest result id they include
    derived_at: float  # when they were last read in full


@dataclass(frozen=True)
class _Entry:
    version: DataVersion
    read: int  # the order in which the version was read: a later read is newer data
    rendered_at: float
    body: bytes


class MatrixCache:
    """Rendered matrices by key, each valid while the data version it was derived from holds.

    One render per key runs at a time, and renders of different keys never wait for each other.
    A request whose entry is out of date while its key renders gets the previous body at once
    (counted ``stale``) rather than queueing behind it; with no render of its key running it
    derives the matrix itself, so a client that asks after a result was recorded always sees it.
    The counts behind each set of policies are kept too: a new result costs a read of the results
    recorded since, not of all of them (on PostgreSQL, counts are read in full again after
    ``MAX_AGE_S``).
    """

    def __init__(self, engine: Engine, metrics: Metrics, entries: int = CACHE_ENTRIES) -> None:
        self._engine = engine
        self._metrics = metrics
        self._capacity = entries
        self._entries: OrderedDict[Hashable, _Entry] = OrderedDict()
        self._reads = itertools.count()
        self._lock = threading.Lock()
        self._flights: weakref.WeakValueDictionary[Hashable, _Flight] = weakref.WeakValueDictionary()
        self._counts: OrderedDict[tuple[int, ...], _Counts] = OrderedDict()
        self._in_id_order = engine.dialect.name == "sqlite"  # results become visible in id order
        self._version: tuple[int, DataVersion, float] | None = None  # (read order, version, when read)

    def _too_old(self, derived_at: float) -> bool:
        return not self._in_id_order and time.monotonic() - derived_at >= MAX_AGE_S

    def peek(self, key: Hashable) -> bytes | None:
        """What `get` would answer at once, without a thread or a query: the cached body of ``key``
        when the data version was read within ``VERSION_FRESH_S`` and the entry derives from it, or
        the previous body while ``key`` renders; else None (`get` reads the version and renders)."""
        with self._lock:
            seen = self._version
            flight = self._flights.get(key)
            previous = self._entries.get(key)
        if seen is None or time.monotonic() - seen[2] >= VERSION_FRESH_S:
            return None
        entry = self._current(key, seen[1])
        if entry is not None:
            return entry.body
        return self._stale(previous) if flight is not None and flight.lock.locked() else None

    def _stale(self, previous: _Entry | None) -> bytes | None:
        """The previous body of a key whose render is running, when there is one young enough."""
        if previous is None or time.monotonic() - previous.rendered_at >= MAX_AGE_S:
            return None
        self._metrics.count_cache("stale")
        return previous.body

    def get(self, key: Hashable, render: Callable[[], bytes]) -> bytes:
        read = next(self._reads)
        with self._engine.connect() as connection:
            version = data_version(connection)
        with self._lock:
            if self._version is None or self._version[0] < read:
                self._version = (read, version, time.monotonic())
        entry = self._current(key, version)
        if entry is not None:
            return entry.body
        with self._lock:
            flight = self._flights.setdefault(key, _Flight())
        if not flight.lock.acquire(blocking=False):
            with self._lock:
                previous = self._entries.get(key)
            if (body := self._stale(previous)) is not None:
                return body
            flight.lock.acquire()
        try:
            entry = self._current(key, version)  # rendered while this request waited
            if entry is not None:
                return entry.body
            self._metrics.count_cache("miss")
            body = render()
            with self._lock:
                previous = self._entries.get(key)
                if previous is None or previous.read < read:
                    self._entries[key] = _Entry(version, read, time.monotonic(), body)
                    self._entries.move_to_end(key)
                    while len(self._entries) > self._capacity:
                        self._entries.popitem(last=False)
            return body
        finally:
            flight.lock.release()

    def _current(self, key: Hashable, version: DataVersion) -> _Entry | None:
        with self._lock:
            entry = self._entries.get(key)
            if entry is None or entry.version != version or self._too_old(entry.rendered_at):
                return None
            self._entries.move_to_end(key)
            self._metrics.count_cache("hit")
            return entry

    def population(self, population_id: int, fmt: str) -> bytes:
        """The matrix over a population's members, in member order, as ``fmt`` (json or png);
        a population of more than ``MAX_MATRIX_POLICIES`` members is a ``UserError``."""

        def render() -> bytes:
            with read_session(self._engine) as session:
                name = get_population(session, population_id).name
                members = member_ids(session, population_id)
                if len(members) > MAX_MATRIX_POLICIES:
                    raise UserError(
                        f"population {population_id} has {len(members)} members: a matrix shows at most "
                        f"{MAX_MATRIX_POLICIES} policies (ask /matrix?policy_ids=... for some of them)"
                    )
                return self._render(session, members, fmt, f"{name}: win rates")

        return self.get(self.population_key(population_id, fmt), render)

    @staticmethod
    def population_key(population_id: int, fmt: str) -> Hashable:
        return fmt, "population", population_id

    @staticmethod
    def policies_key(policy_ids: Sequence[int], fmt: str) -> Hashable:
        return fmt, "policies", canonical_ids(policy_ids)

    def policies(self, policy_ids: Sequence[int], fmt: str) -> bytes:
        """The matrix over ``policy_ids`` in ascending id order, each once, as ``fmt`` (json or png)."""
        ids = canonical_ids(policy_ids)

        def render() -> bytes:
            with read_session(self._engine) as session:
                return self._render(session, ids, fmt, "win rates")

        return self.get(self.policies_key(ids, fmt), render)

    def _render(self, session: Session, policy_ids: Sequence[int], fmt: str, title: str) -> bytes:
        names = [p.name for p in get_policies(session, list(policy_ids))]
        counts, newest = self.counts(session, policy_ids)
        if fmt == "png":
            return render_heatmap(counts.win_rates(), names, title)
        return matrix_json(counts, names, newest)

    def counts(self, session: Session, policy_ids: Sequence[int]) -> tuple[MatchCounts, int]:
        """The counts among ``policy_ids`` and the newest result id they include: those kept for
        these policies plus the results recorded since, or all of them read again."""
        key = tuple(policy_ids)
        newest = session.scalar(sa.select(sa.func.max(MatchResult.id))) or 0
        with self._lock:
            kept = self._counts.get(key)
        if kept is not None and kept.upto <= newest and not self._too_old(kept.derived_at):
            counts = kept.counts if kept.upto == newest else kept.counts.plus(
                load_counts(session, key, after_id=kept.upto, upto_id=newest))
            derived_at = kept.derived_at
        else:
            counts, derived_at = load_counts(session, key, upto_id=newest), time.monotonic()
        with self._lock:
            self._counts[key] = _Counts(counts, newest, derived_at)
            self._counts.move_to_end(key)
            while len(self._counts) > self._capacity:
                self._counts.popitem(last=False)
        return counts, newest
