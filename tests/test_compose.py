"""docker-compose.yml and the Dockerfile, checked without a Docker engine.

The file must be valid against the Compose Specification's JSON schema (vendored in
``tests/data/``, see its README), and it must mean what docs/deployment.md promises: the workers
scale, a real printer gets its device, the ``sim`` profile runs a simulated one, state lives in
volumes, every long-running service has a healthcheck, and every command is one the ``keyprint``
CLI really accepts.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import jsonschema
import pytest
import yaml

from services.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
SCHEMA = REPO / "tests" / "data" / "compose-spec.schema.json"
COMPOSE = REPO / "docker-compose.yml"
DOCKERFILE = REPO / "Dockerfile"

_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?[-?]([^}]*))?\}")


def interpolate(value, env: dict[str, str]):
    """Compose's variable interpolation (``${VAR}``, ``${VAR:-default}``, ``$$``), on a loaded document."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if isinstance(value, str):
        s = _VAR.sub(lambda m: env.get(m.group(1)) or (m.group(2) or ""), value.replace("$$", "\0"))
        return s.replace("\0", "$")
    return value


@pytest.fixture(scope="module")
def schema() -> dict:
    s = json.loads(SCHEMA.read_text())
    jsonschema.Draft7Validator.check_schema(s)
    return s


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def errors(schema: dict, doc: dict) -> list[str]:
    v = jsonschema.Draft7Validator(schema)
    return [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in v.iter_errors(doc)]


def test_compose_file_is_valid_against_the_compose_specification(schema, compose):
    assert errors(schema, compose) == []
    assert errors(schema, interpolate(compose, {})) == []


def test_the_schema_really_rejects_a_broken_file(schema, compose):
    """Guard against a schema that accepts anything: typical mistakes must be caught."""
    broken = json.loads(json.dumps(compose))
    broken["services"]["api"]["ports"] = {"8000": 8000}
    broken["services"]["worker"]["depends_on"] = {"api": {"condition": "when_ready"}}
    broken["services"]["redis"]["healthcheck"]["interval"] = ["5s"]
    broken["services"]["postgres"]["no_such_key"] = True
    found = errors(schema, broken)
    assert any(f.startswith("services/api/ports") for f in found), found
    assert any(f.startswith("services/worker/depends_on") for f in found), found
    assert any(f.startswith("services/redis/healthcheck/interval") for f in found), found
    assert any("no_such_key" in f for f in found), found


def test_the_farm_services_are_all_there(compose):
    services = compose["services"]
    assert {"postgres", "redis", "api", "worker", "printer-1", "printer-sim"} <= set(services)
    for name, svc in services.items():
        for dep in svc.get("depends_on", {}):
            assert dep in services, f"{name} depends on unknown service {dep}"


def test_workers_scale_with_scale_flag(compose):
    """``--scale worker=N`` fails on a fixed container name or a fixed host port."""
    worker = compose["services"]["worker"]
    assert "container_name" not in worker
    assert "ports" not in worker
    env = worker["environment"]
    assert env["KEYPRINT_BROKER_URL"].startswith("redis://redis:")
    assert env["KEYPRINT_DATABASE_URL"].startswith("postgresql+psycopg://")


def test_a_real_printer_gets_its_serial_device_and_the_sim_profile_needs_none(compose):
    real = compose["services"]["printer-1"]
    devices = interpolate(real["devices"], {})
    assert any(d.split(":")[1] == "/dev/ttyUSB0" for d in devices), devices
    assert "/dev/ttyUSB0" in interpolate(real["command"], {})
    sim = compose["services"]["printer-sim"]
    assert sim["profiles"] == ["sim"]
    assert "devices" not in sim
    assert "--simulate" in sim["command"]
    # the real printer is opt-in, so `docker compose --profile sim up` works on a host without one
    assert real.get("profiles") and "sim" not in real["profiles"]


def test_printer_hosts_need_only_the_api_url_and_a_printer_token(compose):
    for name in ("printer-1", "printer-sim"):
        svc = compose["services"][name]
        env = svc.get("environment", {})
        assert "KEYPRINT_DATABASE_URL" not in env and "KEYPRINT_BROKER_URL" not in env, name
        assert "KEYPRINT_PRINTER_TOKEN" in env, name
        assert not svc.get("volumes"), f"{name} must not share the artifacts volume"


def test_state_lives_in_named_volumes(compose):
    assert {"pgdata", "artifacts", "redisdata"} <= set(compose["volumes"])
    vol = {s: [v.split(":") for v in compose["services"][s].get("volumes", [])] for s in compose["services"]}
    assert ["pgdata", "/var/lib/postgresql/data"] in vol["postgres"]
    assert ["artifacts", "/data"] in vol["api"]
    assert ["artifacts", "/data"] in vol["worker"], "workers write artifacts the API serves"


def test_every_long_running_service_has_a_healthcheck(compose):
    for name, svc in compose["services"].items():
        hc = svc.get("healthcheck")
        assert hc and hc.get("test"), f"{name} has no healthcheck"
    assert compose["services"]["api"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert compose["services"]["worker"]["depends_on"]["api"]["condition"] == "service_healthy"


def _keyprint_argv(command) -> list[str] | None:
    argv = command if isinstance(command, list) else shlex.split(command)
    return argv[1:] if argv and argv[0] == "keyprint" else None


@pytest.mark.parametrize("service", ["api", "worker", "printer-1", "printer-sim"])
def test_each_command_is_one_the_cli_accepts(compose, service):
    """A typo in a command would only show when the container starts; parse it here instead."""
    env = {"KEYPRINT_PRINTER_TOKEN": "t"}
    argv = _keyprint_argv(interpolate(compose["services"][service]["command"], env))
    assert argv, f"{service} does not run keyprint"
    args = build_parser().parse_args(argv)
    assert callable(args.func)


def test_the_dockerfile_copies_what_exists_and_runs_unprivileged():
    text = DOCKERFILE.read_text()
    assert text.startswith("#") and "FROM python:3.11" in text
    for line in text.splitlines():
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (REPO / src).exists(), f"Dockerfile copies missing {src}"
    assert re.search(r"^USER (?!root)\S+", text, re.M), "the image must not run as root"
    image = yaml.safe_load(COMPOSE.read_text())["x-keyprint-image"]
    assert image["build"]["dockerfile"] == "Dockerfile"
