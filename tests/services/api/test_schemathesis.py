"""Property-based requests from ``/openapi.json`` (Schemathesis): whatever arrives, never a 5xx.

Bounded (a few examples per operation and role) so the file runs in well under a minute. The SSE
stream is left out: it never ends by design (``test_events`` covers it).
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from tests.services.api.conftest import make_api

MAX_EXAMPLES = 5


def check_operation(op, headers: dict[str, str]) -> None:  # noqa: ANN001
    @given(case=op.as_strategy())
    @settings(max_examples=MAX_EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    def run(case):  # noqa: ANN001
        case.call_and_validate(headers=headers, checks=[not_a_server_error])

    run()


@pytest.mark.slow
def test_no_server_errors(sqlite_settings):
    api = make_api(sqlite_settings)
    api.client.post("/api/printers/register", headers=api.h("printer"), json={"name": "p1", "port": "/dev/null"})
    schema = schemathesis.openapi.from_asgi("/openapi.json", api.app).exclude(path="/api/events")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 20
    for op in operations:
        for role in ("operator", "printer", "alice"):
            check_operation(op, api.h(role))
    sent = sum(s.value for m in api.app.state.metrics.requests.collect() for s in m.samples
               if s.name.endswith("_total"))
    assert sent >= 3 * len(operations)  # it really sent requests (and none answered 5xx)
    api.db.engine.dispose()
