"""Prometheus metrics through prometheus-client, in a registry per app (never the process-wide
one, so that many apps can be built in one process): request counts and latencies per route,
matrix cache outcomes, and gauges of the league's state, read from the database at scrape time."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator, Mapping

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4
from prometheus_client.metrics_core import GaugeMetricFamily, Metric
from starlette.types import ASGIApp, Message, Receive, Scope, Send

CONTENT_TYPE = CONTENT_TYPE_PLAIN_0_0_4
LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)
UNMATCHED_ROUTE = "unmatched"  # 404s share one label so that clients cannot grow the label set
CACHE_OUTCOMES = ("hit", "miss", "stale")

# name -> (help, [(labels, value), ...])
Gauges = Mapping[str, tuple[str, Iterable[tuple[dict[str, str], float]]]]


class _GaugeCollector:
    """Gauges whose values ``read`` returns when Prometheus scrapes."""

    def __init__(self, read: Callable[[], Gauges]) -> None:
        self.read = read

    def collect(self) -> Iterator[Metric]:
        for name, (help_text, samples) in self.read().items():
            samples = list(samples)
            names = sorted({k for labels, _ in samples for k in labels})
            family = GaugeMetricFamily(name, help_text, labels=names)
            for labels, value in samples:
                family.add_metric([labels[k] for k in names], value)
            yield family

    def describe(self) -> list[Metric]:
        return []  # read only at scrape time: registering must not touch the database


# The methods counted by name; any other a client sends is counted as OTHER_METHOD
HTTP_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})
OTHER_METHOD = "other"


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "hcsp_http_requests",
            "HTTP requests answered, by route template and status.",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "hcsp_http_request_duration_seconds",
            "Time to answer an HTTP request, by route template.",
            ["method", "route"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self._cache = Counter(
            "hcsp_matrix_cache",
            "Win-rate matrix look-ups: cached (hit), derived (miss), or the previous one while another "
            "was being derived (stale).",
            ["outcome"],
            registry=self.registry,
        )
        for outcome in CACHE_OUTCOMES:
            self._cache.labels(outcome)  # each outcome shows, at 0, before it first happens

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        method = method if method in HTTP_METHODS else OTHER_METHOD  # a client cannot add series at will
        self.requests.labels(method, route, str(status)).inc()
        self.latency.labels(method, route).observe(seconds)

    def count_cache(self, outcome: str) -> None:
        self._cache.labels(outcome).inc()

    def add_gauges(self, read: Callable[[], Gauges]) -> None:
        self.registry.register(_GaugeCollector(read))

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Times every HTTP request and counts it under its route template (``/policies/{policy_id}``)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or UNMATCHED_ROUTE
            self.metrics.observe(scope["method"], template, status, time.perf_counter() - start)
