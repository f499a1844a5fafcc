"""The job options are the engine's options (server/options.py): one declaration in engine.options
reaches the CLI flags, the REST schema (openapi.json), its 422 messages and the page's form
(GET /api/options), with the same bounds; and a job's options become the engine's AssembleOptions."""

from __future__ import annotations

import argparse

import pytest

from engine import options as O
from seamsim import cli
from server_util import BASE

fastapi = pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from server import Settings, create_app  # noqa: E402
from server.options import CAPS, SERVER_SET, JobOptions, engine_options, option_records, stored_options  # noqa: E402


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("opts"), start_worker=False))
    return TestClient(app, base_url=BASE)  # no lifespan: these routes need no queue


def _assemble_flags() -> dict[str, argparse.Action]:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices["assemble"]._actions}


def _schema_bounds(prop: dict) -> tuple:
    """(lo, lo_open, hi, hi_open) of a JSON-schema property (an Optional one is anyOf [..., null])."""
    p = next((q for q in prop.get("anyOf", [prop]) if q.get("type") != "null"), prop)
    lo = p.get("exclusiveMinimum", p.get("minimum"))
    hi = p.get("exclusiveMaximum", p.get("maximum"))
    return lo, "exclusiveMinimum" in p, hi, "exclusiveMaximum" in p


def test_every_option_reaches_the_cli_the_rest_schema_and_the_page_with_the_same_bounds(client):
    """Adding an option is one edit: each option declared in engine.options has a CLI flag, a field in
    the REST schema and a record in GET /api/options, with its declared bounds (the service's caps
    only lower an upper bound); the options the service sets itself are in neither of its two."""
    flags = _assemble_flags()
    schema = client.get("/openapi.json").json()["components"]["schemas"]["JobOptions"]["properties"]
    page = {r["name"]: r for r in client.get("/api/options").json()}
    assert list(page) == list(JobOptions.model_fields) == list(schema)
    for d in O.describe():
        name = d["name"]
        assert name in flags and O.flag(name) in flags[name].option_strings, name
        if name in SERVER_SET:
            assert name == "body" or (name not in schema and name not in page), name
            continue
        hi, hi_open = d["hi"], d["hi_open"]
        if name in CAPS:
            assert hi is None or CAPS[name] < hi
            hi, hi_open = CAPS[name], False
        rec = page[name]
        assert (rec["lo"], rec["lo_open"], rec["hi"], rec["hi_open"]) == (d["lo"], d["lo_open"], hi, hi_open), name
        assert (rec["type"], rec["default"], rec["unit"], rec["group"], rec["choices"]) == (
            d["type"], d["default"], d["unit"], d["group"], d["choices"]), name
        lo_s, lo_open_s, hi_s, hi_open_s = _schema_bounds(schema[name])
        assert (lo_s, hi_s) == (d["lo"], hi) and (lo_open_s, hi_open_s) == (d["lo_open"] and d["lo"] is not None,
                                                                            hi_open and hi is not None), name
        assert schema[name]["default"] == d["default"] and schema[name]["unit"] == d["unit"], name
    for own in ("body", "wall_time_cap_s", "name"):  # the service's own fields come first
        assert page[own]["group"] == "job"
    assert "/api/options" in client.get("/openapi.json").json()["paths"]


def test_a_bad_option_answers_422_naming_the_field_its_bound_and_unit(client, tmp_path):
    r = client.post("/api/validate", json={"pattern_name": "tube", "options": {"sew_time_max": 61, "dt": 0.5,
                                                                                  "cell_cm": 0.01}})
    assert r.status_code == 422
    texts = {p["field"]: p["text"] for p in r.json()["problems"]}
    assert "sew_time_max" in texts["sew_time_max"] and "less than or equal to 60" in texts["sew_time_max"]
    assert "(0, 60] s" in texts["sew_time_max"]  # the service's cap, with its unit
    assert "(0, 0.01] s" in texts["dt"]
    assert "greater than or equal to 0.1" in texts["cell_cm"] and "[0.1, 20] cm" in texts["cell_cm"]
    r = client.post("/api/validate", json={"pattern_name": "tube", "options": {"threads": 4}})
    assert r.status_code == 422 and r.json()["problems"][0]["field"] == "threads"  # the service sets it


def test_job_options_become_the_engine_options():
    opts = JobOptions(body="none", sew_damping=3.0, self_collision=False, seed=7, name="x", wall_time_cap_s=5)
    stored = stored_options(opts)
    assert stored == {"body": "none", "sew_damping": 3.0, "self_collision": False, "seed": 7, "name": "x",
                      "wall_time_cap_s": 5.0}
    asm = engine_options(stored, body="none", max_particles=1234, sew_time_max=0.5, drape_time_max=0.2)
    want = O.options_from_flat({"body": "none", "max_particles": 1234, "seed": 7, "sew_damping": 3.0,
                                "self_collision": False, "sew_time_max": 0.5, "drape_time_max": 0.2,
                                "drape_time_min": 0.2})
    assert asm == want
    # what the job gave wins over the service's default caps; nothing given: the engine's defaults
    asm = engine_options({"body": "default", "sew_time_max": 2.0}, body="default", max_particles=10,
                         sew_time_max=0.5)
    assert asm.sim.sew_time_max == 2.0 and asm.sim.drape_time_max == O.SimOptions().drape_time_max
    assert engine_options({}, body="default", max_particles=10).sim == O.SimOptions()


def test_the_records_are_the_engines_with_the_caps():
    recs = {r["name"]: r for r in option_records()}
    engine = {d["name"]: d for d in O.describe()}
    for name, r in recs.items():
        if name in engine and name not in CAPS and name not in SERVER_SET:
            assert r == engine[name]
    assert recs["drape_time_max"]["bounds"] == "(0, 120] s" and engine["drape_time_max"]["bounds"] == "(0, 3600] s"
