"""Bearer tokens and roles: 401 without a valid token, 403 for a role that does not fit."""

from __future__ import annotations

import pytest

from shared.auth import Role, has_role, hash_secret, revoke_token
from shared.db.models import ApiToken
from tests.services.api.conftest import ready_job, submit


@pytest.mark.parametrize(
    ("method", "path"),
    [("get", "/api/jobs"), ("post", "/api/jobs"), ("get", "/api/jobs/x"), ("get", "/api/printers"),
     ("get", "/api/blanks"), ("post", "/api/printers/register"), ("get", "/api/events")],
)
def test_401_without_a_token(sqlite_api, method, path):
    r = getattr(sqlite_api.client, method)(path)
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert "token" in r.json()["detail"]


def test_401_for_an_unknown_or_revoked_token(sqlite_api):
    bad = {"Authorization": "Bearer kp_not-a-real-token"}
    assert sqlite_api.client.get("/api/jobs", headers=bad).status_code == 401
    with sqlite_api.db.session() as s:
        row = s.query(ApiToken).filter_by(name="bob").one()
        revoke_token(s, row.id)
    r = sqlite_api.client.get("/api/jobs", headers=sqlite_api.h("bob"))
    assert r.status_code == 401 and "revoked" in r.json()["detail"]


def test_tokens_are_stored_hashed(sqlite_api):
    with sqlite_api.db.session() as s:
        hashes = {t.token_hash for t in s.query(ApiToken)}
    assert sqlite_api.tokens["alice"] not in hashes
    assert hash_secret(sqlite_api.tokens["alice"]) in hashes


def test_403_for_a_submitter_approving(api, synthetic):
    job_id = ready_job(api, synthetic)
    r = api.client.post(f"/api/jobs/{job_id}/approve", headers=api.h("alice"))
    assert r.status_code == 403 and "operator" in r.json()["detail"]
    assert api.client.get(f"/api/jobs/{job_id}", headers=api.h("alice")).json()["status"] == "ready"


def test_printer_tokens_reach_only_printer_endpoints(sqlite_api, synthetic):
    r = submit(sqlite_api, synthetic, who="printer")
    assert r.status_code == 403
    job_id = submit(sqlite_api, synthetic).json()["id"]
    assert sqlite_api.client.post(f"/api/jobs/{job_id}/cancel", headers=sqlite_api.h("printer")).status_code == 403
    r = sqlite_api.client.post("/api/printers/register", headers=sqlite_api.h("alice"),
                               json={"name": "p1", "port": "/dev/null"})
    assert r.status_code == 403
    r = sqlite_api.client.post("/api/printers/register", headers=sqlite_api.h("printer"),
                               json={"name": "p1", "port": "/dev/null"})
    assert r.status_code == 200
    r = sqlite_api.client.post("/api/printers/p1/pause", headers=sqlite_api.h("printer"))
    assert r.status_code == 403


def test_blanks_need_an_operator_to_change(sqlite_api):
    blank = '{"name": "NEW-1", "cut": "edge", "length": 28, "width": 8, "thickness": 2, "handle": {"length": 20, "width": 20}}'
    r = sqlite_api.client.post("/api/blanks", headers=sqlite_api.h("alice"), data={"blank": blank})
    assert r.status_code == 403
    r = sqlite_api.client.post("/api/blanks", headers=sqlite_api.h("olga"), data={"blank": blank})
    assert r.status_code == 201 and r.json()["name"] == "NEW-1"
    r = sqlite_api.client.post("/api/blanks", headers=sqlite_api.h("olga"), data={"blank": blank})
    assert r.status_code == 409
    r = sqlite_api.client.post("/api/blanks", headers=sqlite_api.h("olga"), data={"blank": '{"name": "X"}'})
    assert r.status_code == 422 and r.json()["detail"].startswith("blank: ")
    img = sqlite_api.client.get("/api/blanks/NEW-1/reference-image", headers=sqlite_api.h("alice"))
    assert img.status_code == 200 and img.content[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("actual", "required", "ok"),
    [
        (Role.admin, Role.operator, True), (Role.operator, Role.submitter, True),
        (Role.submitter, Role.operator, False), (Role.operator, Role.admin, False),
        (Role.printer, Role.submitter, False), (Role.printer, Role.printer, True),
        (Role.operator, Role.printer, False), (Role.admin, Role.printer, True),
    ],
)
def test_role_ranks(actual, required, ok):
    assert has_role(actual, required) is ok


def test_me_names_the_token_and_its_role(sqlite_api):
    assert sqlite_api.client.get("/api/me", headers=sqlite_api.h("olga")).json()["role"] == "operator"
    me = sqlite_api.client.get("/api/me", headers=sqlite_api.h("alice")).json()
    assert me["name"] == "alice" and me["role"] == "submitter"
    assert sqlite_api.client.get("/api/me").status_code == 401
