"""Derived win-rate matrices for the API, as JSON bytes and PNG heatmaps, cached until the data
they derive from changes. The mathematics is ``league.matrix``'s; this module renders and caches."""

from __future__ import annotations

import itertools
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence

import numpy as np
import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.orm import Session

from api.heatmap import render_heatmap
from api.metrics import Metrics
from api.schemas import MatrixOut
from league.db import read_session
from league.matrix import MatchCounts, load_counts
from league.models import MatchResult, Policy, PopulationMember
from league.registry import get_policies, get_population, member_ids

CACHE_ENTRIES = 64
DECIMALS = 6  # win rates and interval bounds to 1e-6: the counts alongside are exact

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


def _cells(matrix: np.ndarray) -> list[list[float | None]]:
    return [[None if np.isnan(v) else v for v in row] for row in np.round(matrix, DECIMALS).tolist()]


def matrix_json(counts: MatchCounts, names: Sequence[str], last_result_id: int) -> bytes:
    low, high = counts.intervals()
    body = MatrixOut(
        policy_ids=list(counts.policy_ids),
        policy_names=list(names),
        last_result_id=last_result_id,
        win_rates=_cells(counts.win_rates()),
        payoff=_cells(counts.payoff()),
        wins=counts.wins.tolist(),
        draws=counts.draws.tolist(),
        losses=counts.losses.tolist(),
        episodes=counts.episodes.tolist(),
        ci_low=np.round(low, DECIMALS).tolist(),
        ci_high=np.round(high, DECIMALS).tolist(),
        unplayed=counts.unplayed(),
    )
    return body.model_dump_json().encode()


class MatrixCache:
    """Rendered matrices by key, all dropped when the data version moves on (LRU within one).
    One render runs at a time: requests that miss together wait for the first one's result
    instead of each deriving the same matrix (rendering holds the GIL anyway)."""

    def __init__(self, engine: Engine, metrics: Metrics, entries: int = CACHE_ENTRIES) -> None:
        self._engine = engine
        self._metrics = metrics
        self._entries = entries
        self._version: DataVersion | None = None
        self._version_read = -1  # the read that established _version
        self._reads = itertools.count()
        self._rendered: OrderedDict[Hashable, bytes] = OrderedDict()
        self._lock = threading.Lock()
        self._render_lock = threading.Lock()

    def get(self, key: Hashable, render: Callable[[], bytes]) -> bytes:
        read = next(self._reads)
        with self._engine.connect() as connection:
            version = data_version(connection)
        cached = self._lookup(key, version, read)
        if cached is not None:
            return cached
        with self._render_lock:
            cached = self._lookup(key, version, read)
            if cached is not None:
                return cached
            self._metrics.cache["miss"] += 1
            rendered = render()
            with self._lock:
                if version == self._version:
                    self._rendered[key] = rendered
                    while len(self._rendered) > self._entries:
                        self._rendered.popitem(last=False)
            return rendered

    def _lookup(self, key: Hashable, version: DataVersion, read: int) -> bytes | None:
        with self._lock:
            if version != self._version and read > self._version_read:
                self._rendered.clear()
                self._version, self._version_read = version, read
            # A read that began before the current version was seen does not roll it back: what
            # is cached is at least as new as what that read saw.
            cached = self._rendered.get(key)
            if cached is not None:
                self._rendered.move_to_end(key)
                self._metrics.cache["hit"] += 1
            return cached

    def population(self, population_id: int, fmt: str) -> bytes:
        """The matrix over a population's members, in member order, as ``fmt`` (json or png)."""

        def render() -> bytes:
            with read_session(self._engine) as session:
                name = get_population(session, population_id).name
                return self._render(session, member_ids(session, population_id), fmt, f"{name}: win rates")

        return self.get((fmt, "population", population_id), render)

    def policies(self, policy_ids: Sequence[int], fmt: str) -> bytes:
        """The matrix over ``policy_ids`` in the order given, as ``fmt`` (json or png)."""

        def render() -> bytes:
            with read_session(self._engine) as session:
                return self._render(session, policy_ids, fmt, "win rates")

        return self.get((fmt, "policies", tuple(policy_ids)), render)

    @staticmethod
    def _render(session: Session, policy_ids: Sequence[int], fmt: str, title: str) -> bytes:
        names = [p.name for p in get_policies(session, list(policy_ids))]
        counts = load_counts(session, policy_ids)
        if fmt == "png":
            return render_heatmap(counts.win_rates(), names, title)
        newest = session.scalar(sa.select(sa.func.max(MatchResult.id))) or 0
        return matrix_json(counts, names, newest)
