"""Prometheus text exposition (format 0.0.4), written by hand: request counts and latencies per
route, matrix cache hits, and gauges of the league's state read at scrape time."""

from __future__ import annotations

import bisect
import time
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from starlette.types import ASGIApp, Message, Receive, Scope, Send

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)
UNMATCHED_ROUTE = "unmatched"  # 404s share one label so that clients cannot grow the label set


@dataclass
class Histogram:
    buckets: list[int] = field(default_factory=lambda: [0] * len(LATENCY_BUCKETS_S))
    total_s: float = 0.0
    count: int = 0

    def observe(self, seconds: float) -> None:
        index = bisect.bisect_left(LATENCY_BUCKETS_S, seconds)
        if index < len(self.buckets):
            self.buckets[index] += 1
        self.total_s += seconds
        self.count += 1


class Metrics:
    def __init__(self) -> None:
        self.requests: dict[tuple[str, str, str], int] = defaultdict(int)
        self.latency: dict[tuple[str, str], Histogram] = defaultdict(Histogram)
        self.cache: dict[str, int] = {"hit": 0, "miss": 0, "stale": 0}

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        self.requests[(method, route, str(status))] += 1
        self.latency[(method, route)].observe(seconds)

    def render(self, gauges: Mapping[str, tuple[str, Iterable[tuple[dict[str, str], float]]]]) -> str:
        """The exposition text; ``gauges``: name -> (help, [(labels, value), ...])."""
        lines = [
            "# HELP hcsp_http_requests_total HTTP requests answered, by route template and status.",
            "# TYPE hcsp_http_requests_total counter",
        ]
        for (method, route, status), count in sorted(self.requests.items()):
            lines.append(
                _sample("hcsp_http_requests_total", {"method": method, "route": route, "status": status}, count)
            )
        lines += [
            "# HELP hcsp_http_request_duration_seconds Time to answer an HTTP request, by route template.",
            "# TYPE hcsp_http_request_duration_seconds histogram",
        ]
        for (method, route), hist in sorted(self.latency.items()):
            labels = {"method": method, "route": route}
            cumulative = 0
            for bound, count in zip(LATENCY_BUCKETS_S, hist.buckets, strict=True):
                cumulative += count
                lines.append(
                    _sample("hcsp_http_request_duration_seconds_bucket", {**labels, "le": repr(bound)}, cumulative)
                )
            lines.append(_sample("hcsp_http_request_duration_seconds_bucket", {**labels, "le": "+Inf"}, hist.count))
            lines.append(_sample("hcsp_http_request_duration_seconds_sum", labels, hist.total_s))
            lines.append(_sample("hcsp_http_request_duration_seconds_count", labels, hist.count))
        lines += [
            "# HELP hcsp_matrix_cache_total Win-rate matrix look-ups: cached (hit), derived (miss), or the previous "
            "one while another was being derived (stale).",
            "# TYPE hcsp_matrix_cache_total counter",
        ]
        lines += [_sample("hcsp_matrix_cache_total", {"outcome": k}, v) for k, v in sorted(self.cache.items())]
        for name, (help_text, samples) in gauges.items():
            lines += [f"# HELP {name} {help_text}", f"# TYPE {name} gauge"]
            lines += [_sample(name, labels, value) for labels, value in samples]
        return "\n".join(lines) + "\n"


def _sample(name: str, labels: Mapping[str, str], value: float) -> str:
    if not labels:
        return f"{name} {value}"
    inner = ",".join(f'{k}="{_escape(v)}"' for k, v in labels.items())
    return f"{name}{{{inner}}} {value}"


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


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
