"""schemathesis against the app's own OpenAPI spec, in process: no 500s, responses match their schema."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from typing import Any

import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from schemathesis.checks import not_a_server_error
from schemathesis.python import asgi
from schemathesis.specs.openapi.checks import response_schema_conformance

from lab.fleet.sessions import tarball, tiny_session
from service.app import create_app
from service.settings import AuthSettings, Settings

#: Operations that start background work (training a model) would make a fuzz run slow and noisy.
SKIPPED = {"start_training"}
EXAMPLES = 8


@schemathesis.serializer("application/gzip", "image/png")
def _binary(ctx: schemathesis.SerializationContext, value: Any) -> dict[str, Any]:
    """Binary request bodies (session tarballs, plot images) go out as raw bytes."""
    return {"data": value if isinstance(value, bytes) else str(value).encode()}


@pytest.fixture
def seeded(app_settings: Callable[..., Settings]) -> Iterator[tuple[FastAPI, dict[str, Any]]]:
    """An app (auth off) over a map with two applied sessions, and real path parameters of that map."""
    settings = app_settings(auth=AuthSettings(enabled=False))
    map_name = f"fuzz-{uuid.uuid4().hex[:6]}"
    with TestClient(create_app(settings)) as client:
        for seed in (0, 1):
            body = tarball(tiny_session(map_name, "spot", f"s{seed}", seed=seed, with_images=True))
            response = client.post(f"/maps/{map_name}/sessions", content=body)
            assert response.status_code == 201, response.text
        sessions = client.get(f"/maps/{map_name}/sessions").json()["data"]
        objects = client.get(f"/maps/{map_name}/objects").json()["data"]
        views = client.get(f"/maps/{map_name}/objects/{objects[0]['id']}/views").json()["data"]
    real = {
        "map_name": map_name,
        "session_id": sessions[0]["id"],
        "object_id": objects[0]["id"],
        "view_id": views[0],
    }
    app = create_app(settings)
    try:
        yield app, real
    finally:
        asgi.shutdown_lifespans()


def _operations(app: FastAPI) -> list[Any]:
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    found = [result.ok() for result in schema.get_all_operations()]
    return [op for op in found if op.definition.raw.get("operationId") not in SKIPPED]


def test_openapi_every_operation_fuzzed_no_500_and_schema_conformant(seeded: tuple[FastAPI, dict[str, Any]]) -> None:
    """Generated valid and invalid requests to every operation never get a 500 and match the documented schema."""
    app, real = seeded
    operations = _operations(app)
    assert len(operations) > 15
    failures: list[str] = []
    for operation in operations:
        for mode in (schemathesis.GenerationMode.POSITIVE, schemathesis.GenerationMode.NEGATIVE):

            @settings(
                max_examples=EXAMPLES,
                deadline=None,
                database=None,
                suppress_health_check=list(HealthCheck),
            )
            @given(case=operation.as_strategy(generation_mode=mode), use_real=st.booleans())
            def run(case: Any, use_real: bool) -> None:
                if use_real and case.path_parameters:
                    case.path_parameters = {k: real.get(k, v) for k, v in case.path_parameters.items()}
                case.call_and_validate(checks=[not_a_server_error, response_schema_conformance])

            try:
                run()
            except Unsatisfiable:
                # Nothing to make invalid: the operation takes no parameters and no body.
                assert mode is schemathesis.GenerationMode.NEGATIVE
            except Exception as exc:
                failures.append(f"{operation.label} ({mode.value}): {exc}"[:2000])
    assert not failures, "\n\n".join(failures)
