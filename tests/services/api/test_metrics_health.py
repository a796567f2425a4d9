"""``/metrics`` (Prometheus) and ``/healthz``."""

from __future__ import annotations

from datetime import timedelta

from prometheus_client.parser import text_string_to_metric_families

from shared.db.models import utcnow
from shared.jobs import record_stage_run
from tests.services.api.conftest import submit


def samples(text: str) -> dict[tuple[str, tuple], float]:
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_count_jobs_requests_and_stage_durations(api, synthetic):
    submit(api, synthetic)
    submit(api, synthetic)
    api.client.get("/api/jobs", headers=api.h("olga"))
    now = utcnow()
    with api.db.session() as s:
        record_stage_run(s, "j1", "reconstructing", "ok", now - timedelta(seconds=3), now)
        record_stage_run(s, "j2", "reconstructing", "ok", now - timedelta(seconds=30), now)
    m = samples(api.client.get("/metrics").text)
    assert m[("keyprint_jobs", (("status", "submitted"),))] == 2
    assert m[("keyprint_jobs", (("status", "ready"),))] == 0
    assert m[("keyprint_http_requests_total", (("method", "POST"), ("route", "/api/jobs"), ("status", "201")))] == 2
    assert m[("keyprint_http_requests_total", (("method", "GET"), ("route", "/api/jobs"), ("status", "200")))] == 1
    stage = (("outcome", "ok"), ("stage", "reconstructing"))
    assert m[("keyprint_stage_duration_seconds_count", stage)] == 2
    assert abs(m[("keyprint_stage_duration_seconds_sum", stage)] - 33) < 1e-6
    assert m[("keyprint_stage_duration_seconds_bucket", tuple(sorted((*stage, ("le", "5.0")))))] == 1
    assert any(k[0] == "keyprint_http_request_duration_seconds_bucket" for k in m)


def test_healthz_reports_database_and_broker(api):
    r = api.client.get("/healthz")
    assert r.status_code == 200
    assert r.json() == {"status": "ok", "database": "ok", "broker": "ok"}


def test_healthz_is_503_when_the_broker_is_unreachable(sqlite_settings):
    from tests.services.api.conftest import make_api

    api = make_api(sqlite_settings.model_copy(update={"broker_url": "redis://127.0.0.1:1/0"}))
    r = api.client.get("/healthz")
    assert r.status_code == 503
    assert r.json()["status"] == "degraded" and r.json()["broker"].startswith("unreachable")
