"""Prometheus metrics: HTTP requests (counted per route template), jobs by status, stage durations.

Jobs and stage durations come from the database at scrape time (workers run in other processes;
the ``stage_runs`` table is their append-only record), so every API replica reports the same
numbers. Each app gets its own registry, so several apps in one process (tests) do not clash.
"""

from __future__ import annotations

import time

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily, HistogramMetricFamily
from sqlalchemy import func, select

from shared.db import Database
from shared.db.models import Job, Printer, StageRun
from shared.schemas.job import JobStatus, PrinterState

STAGE_BUCKETS = (0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300)


class DatabaseCollector:
    """Scrape-time gauges from the database."""

    def __init__(self, db: Database):
        self.db = db

    def describe(self):  # no samples at registration (the database may not be ready)
        return []

    def collect(self):
        jobs = GaugeMetricFamily("keyprint_jobs", "jobs by status", labels=["status"])
        printers = GaugeMetricFamily("keyprint_printers", "printers by state", labels=["state"])
        stages = HistogramMetricFamily(
            "keyprint_stage_duration_seconds", "worker stage run durations", labels=["stage", "outcome"]
        )
        with self.db.session() as s:
            counts = dict(s.execute(select(Job.status, func.count()).group_by(Job.status)).all())
            pcounts = dict(s.execute(select(Printer.state, func.count()).group_by(Printer.state)).all())
            cols = [func.count(), func.coalesce(func.sum(StageRun.duration_s), 0.0)]
            cols += [func.count().filter(StageRun.duration_s <= b) for b in STAGE_BUCKETS]
            runs = s.execute(
                select(StageRun.stage, StageRun.outcome, *cols).group_by(StageRun.stage, StageRun.outcome)
            ).all()
        for status in JobStatus:
            jobs.add_metric([status.value], counts.get(status.value, 0))
        for state in PrinterState:
            printers.add_metric([state.value], pcounts.get(state.value, 0))
        for stage, outcome, count, total, *below in runs:
            buckets = [(str(float(b)), n) for b, n in zip(STAGE_BUCKETS, below, strict=True)]
            buckets.append(("+Inf", count))
            stages.add_metric([stage, outcome], buckets, float(total))
        yield jobs
        yield printers
        yield stages


class Metrics:
    def __init__(self, db: Database):
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "keyprint_http_requests", "HTTP requests", ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "keyprint_http_request_duration_seconds", "HTTP request latency", ["method", "route"],
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10),
            registry=self.registry,
        )
        self.registry.register(DatabaseCollector(db))


class MetricsMiddleware:
    """ASGI middleware: count and time every HTTP request by its route template (not its raw path)."""

    def __init__(self, app, metrics: Metrics):  # noqa: ANN001
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope, receive, send):  # noqa: ANN001
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = {"code": 500}

        async def send_wrapper(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                route = scope.get("route")
                label = getattr(route, "path", None) or "unmatched"
                self.metrics.latency.labels(scope["method"], label).observe(time.perf_counter() - start)
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            label = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(scope["method"], label, str(status["code"])).inc()
