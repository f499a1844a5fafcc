"""The API fuzzed from its own OpenAPI document (schemathesis): every operation gets generated
requests, valid and invalid; no answer may be a server error, every answer must be one the
document lists (status, content type, headers, body schema), invalid requests must be refused and
valid ones accepted (but for the geometry refusals the document states). Runs against a real uvicorn on a
loopback port (real HTTP: a reset connection fails too), with a queue that stores jobs but does
not run them, about 40 s on 2 cores."""

from __future__ import annotations

import threading
import time

import pytest

schemathesis = pytest.importorskip("schemathesis", reason="schemathesis is in the test extra")
import httpx  # noqa: E402
import uvicorn  # noqa: E402
from hypothesis import HealthCheck, Phase, settings  # noqa: E402

from schemathesis.core.failures import Failure  # noqa: E402
from schemathesis.specs.openapi.checks import positive_data_acceptance  # noqa: E402

from server import Settings, create_app  # noqa: E402
from bench.viewcost import free_port  # noqa: E402

EXAMPLES = 25  # per operation (about 250 requests in all)


@pytest.fixture(scope="module")
def base_url(tmp_path_factory):
    from engine import warm_visibility
    warm_visibility()  # compiling the validation kernels (seconds on a fresh checkout) is no request's time
    port = free_port()
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("fuzz-data"), port=port, start_worker=False,
                              max_queued=8, max_particles=20_000, max_pattern_bytes=200_000, max_mesh_bytes=200_000,
                              validate_cpu_s=3, validate_wall_s=5))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    t = threading.Thread(target=server.run, daemon=True)
    t.start()
    base = f"http://127.0.0.1:{port}"
    for _ in range(300):
        try:
            if httpx.get(base + "/healthz", timeout=1).status_code in (200, 503):
                break
        except httpx.HTTPError:
            time.sleep(0.1)
    yield base
    server.should_exit = True
    t.join(20)


# the document as the service serves it (building an app opens nothing: the data dir is never made)
schema = schemathesis.openapi.from_dict(create_app(Settings(data_dir="unused-fuzz-dir", start_worker=False)).openapi())
# the coverage phase walks every schema keyword's boundary: ~700 requests for the pattern body alone,
# too many for the suite's minute; the generated examples (valid and invalid) stay
schema.config.phases.coverage.enabled = False


GEOMETRY_CHECKED = {"POST /api/jobs", "POST /api/validate"}  # their 422 says: schema-valid, geometry refused


@schemathesis.check
def schema_valid_data_is_accepted(ctx, response, case):
    """positive_data_acceptance, with the one exception the document states (GEOMETRY_422 in
    server/app.py): a pattern that matches the schema may fail the geometry checks, a body mesh file
    may hold no mesh. Such a 422 must list problems of the pattern or the mesh only, never of the
    request's form or its options (those the schema describes, so a schema-valid request has none)."""
    meta = case.meta
    if (response.status_code == 422 and case.operation.label in GEOMETRY_CHECKED and meta is not None
            and meta.generation.mode.is_positive):
        probs = response.json().get("problems") or []
        odd = [p for p in probs if p.get("where", "").startswith(("request", "pattern_name", "options"))
               and p.get("field") != "body_mesh"]  # "upload" with no usable mesh file: the file's matter
        if probs and not odd:
            return True
        raise Failure(operation=case.operation.label, title="Schema-valid request refused",
                      message=f"a schema-valid request got 422 for something the schema describes: {odd or probs}")
    return positive_data_acceptance(ctx, response, case)


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          phases=(Phase.explicit, Phase.generate), suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_openapi_document(case, base_url):
    # every check; schema-valid data must be accepted, except for the geometry refusals the
    # document states (schema_valid_data_is_accepted)
    case.call_and_validate(base_url=base_url, timeout=30, excluded_checks=[positive_data_acceptance],
                           additional_checks=[schema_valid_data_is_accepted])
