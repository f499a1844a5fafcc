"""Bounded work per request: the pattern limits (engine/pattern.py), the worst accepted uploads
(bench/worstcase.py, figures printed), adversarial patterns refused with clear errors within a
time bound, options checked before a job exists, bodies bounded while they stream, and the
validation process (server/sandbox.py) stopped by its budget or by a client that left."""

from __future__ import annotations

import asyncio
import json
import math
import os
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.worstcase import CASES, measure
from engine import pattern as P
from server_util import BASE, TINY_OPTIONS, tiny_pattern

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from server import Settings, create_app, sandbox  # noqa: E402

BOUND_S = 10.0  # generous: a property of the algorithm (near-linear), not a timing


def test_worst_accepted_uploads_are_accepted_within_the_bound():
    # the figures (under 1 s each) are printed by `python -m bench.worstcase`; here only a guard,
    # which compiling the numba kernels (seconds on a fresh install) is no part of
    from engine import warm_visibility
    warm_visibility()
    for r in measure():
        assert not r["errors"], (r["case"], r["errors"][:3])  # accepted: they sit exactly at the limits
        assert r["cpu_seconds"] < BOUND_S, r  # CPU: a shared machine's load stretches wall time


def _one_over(name: str) -> dict:
    pat = CASES[name]()
    if name == "many-pieces":
        pat["pieces"].append(dict(pat["pieces"][0], name="one-too-many"))
    elif name == "big-pieces":
        pat["pieces"][0]["outline"].append([0.0, 0.0])
    elif name == "strips":
        pat["pieces"].append({"name": "one-too-many", "outline": [[0, -20], [490, -20], [490, -17], [0, -17]]})
    return pat


@pytest.mark.parametrize("make, words", [
    (lambda: _one_over("many-pieces"), f"at most {P.MAX_PIECES} items"),
    (lambda: _one_over("big-pieces"), f"at most {P.MAX_VERTICES_PER_PIECE} items"),
    (lambda: _one_over("strips"), f"bonding particles and hem points, over the limit of {P.MAX_TIE_POINTS:,}"),
    (lambda: {**tiny_pattern(), "name": "x" * (P.MAX_NAME_LENGTH + 1)}, f"at most {P.MAX_NAME_LENGTH} characters"),
    (lambda: {**tiny_pattern(), "seams": tiny_pattern()["seams"] * (P.MAX_SEAMS + 1)}, f"at most {P.MAX_SEAMS} items"),
    (lambda: {"units": "cm", "pieces": [{"name": f"p{k}", "outline": [[0, 0], [1, 0], [1, 1]] * 1000}
                                        for k in range(7)]}, "over the limit of 20,000"),
])
def test_one_over_a_limit_is_a_clear_error(make, words):
    t0 = time.perf_counter()
    geom, probs = P.check_pattern(make())
    assert time.perf_counter() - t0 < BOUND_S
    assert geom is None and any(words in str(p) for p in probs), [str(p) for p in probs][:5]


def test_quadratic_cases_of_old_are_linear_now():
    """60,000 vertices took 50 CPU-s before (prefix sums and the crossing search were quadratic):
    a self-crossing outline at the per-piece limit is located in well under the bound."""
    n = P.MAX_VERTICES_PER_PIECE
    pts = [[50 * math.cos(2 * math.pi * k / n), 50 * math.sin(2 * math.pi * k / n)] for k in range(n)]
    pts[n // 2], pts[n // 2 + 1] = pts[n // 2 + 1], pts[n // 2]  # one bow tie
    t0 = time.perf_counter()
    geom, probs = P.check_pattern({"units": "cm", "pieces": [{"name": "ring", "outline": pts}]})
    assert time.perf_counter() - t0 < BOUND_S
    [p] = [p for p in probs if p.level == "error"]
    assert "self-intersecting" in p.message and f"edge {n // 2 - 1} " in p.message, p


def test_a_piece_of_astronomic_size_is_refused_not_a_crash():
    """Found by the fuzzer: two pieces, one vast (area overflowing to inf), made the particle
    estimate raise OverflowError (a 500); it is a clear error about the size."""
    pieces = [{"name": "vast", "outline": [[0, 0], [1.7e308, 0], [1.7e308, 1.7e308], [0, 1.7e308]]},
              {"name": "fine", "outline": [[0, 0], [10, 0], [10, 10]]}]
    geom, probs = P.check_pattern({"units": "mm", "pieces": pieces})
    assert geom is None and any("over the 5 m limit" in str(p) for p in probs), [str(p) for p in probs]


JSON_VALUES = st.recursive(st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
                           max_leaves=20)
NUMBER = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e300, -1e300, 1e-300, 0.0])


@settings(max_examples=60)
@given(st.one_of(JSON_VALUES, st.fixed_dictionaries({"units": st.sampled_from(["cm", "m", "mm", "in"]),
                                                      "pieces": JSON_VALUES})))
def test_arbitrary_json_is_refused_with_named_problems(doc):
    geom, probs = P.check_pattern(doc if isinstance(doc, dict) else json.dumps(doc))
    if geom is None:
        assert probs and all(p.level in ("error", "warning") and p.where and p.message for p in probs)


@settings(max_examples=40)
@given(tx=NUMBER, rot=NUMBER, radius=NUMBER, grain=NUMBER, scale=st.sampled_from([1e-6, 1.0, 1e6]))
def test_absurd_numbers_are_refused_or_give_finite_geometry(tx, rot, radius, grain, scale):
    pat = tiny_pattern()
    pat["pieces"][0]["placement"] = {"translation": [tx, 0, 0], "rotation_deg": [rot, 0, 0],
                                     **({"wrap": {"radius": radius}} if radius > 0 else {})}
    pat["pieces"][0]["grain_deg"] = grain
    pat["pieces"][1]["outline"] = [[x * scale, y * scale] for x, y in pat["pieces"][1]["outline"]]
    t0 = time.perf_counter()
    geom, probs = P.check_pattern(pat)
    assert time.perf_counter() - t0 < BOUND_S
    if geom is None:
        assert [p for p in probs if p.level == "error"]
        return
    import numpy as np
    for pc in geom.pieces:
        assert np.isfinite(pc.outline.points).all() and np.isfinite(pc.translation).all()


def test_deep_nesting_and_wrong_types_are_clear_errors():
    _, probs = P.check_pattern("[" * 100_000 + "]" * 100_000)
    assert "nested 100,000 levels deep" in str(probs[0]) or "nested 100000 levels deep" in str(probs[0])
    for doc, words in ((5, "got a number"), ([1, 2], "got an array"), (None, "got null")):
        _, probs = P.check_pattern(doc)
        assert words in str(probs[0]), probs


# ------------------------------------------------------------------------------------------ the API
@pytest.fixture(scope="module")
def client(tmp_path_factory):
    d = tmp_path_factory.mktemp("limits")
    app = create_app(Settings(data_dir=d, start_worker=False, max_pattern_bytes=300_000, max_mesh_bytes=300_000))
    with TestClient(app, base_url=BASE) as c:
        yield c


def _count(client) -> int:
    return client.get("/api/jobs").json()["total"]


@pytest.mark.parametrize("opts, field", [
    ({"wall_time_cap_s": "inf"}, "wall_time_cap_s"), ({"wall_time_cap_s": 1e308 * 10}, "wall_time_cap_s"),
    ({"wall_time_cap_s": 1e9}, "wall_time_cap_s"), ({"sew_time_max": "nan"}, "sew_time_max"),
    ({"cell_cm": -1}, "cell_cm"), ({"seed": 2**40}, "seed"), ({"name": "n" * 500}, "name"),
])
def test_bad_options_are_refused_before_a_job_exists(client, opts, field):
    before = _count(client)
    body = json.dumps({"pattern": tiny_pattern(), "options": {**TINY_OPTIONS, **opts}}, allow_nan=True)
    r = client.post("/api/jobs", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and any(p["field"] == field for p in r.json()["problems"]), r.text
    assert _count(client) == before


@pytest.mark.parametrize("body", [
    '{"pattern": 5}', '{"pattern": [1, 2]}', '{"pattern": "text"}', '{"pattern_name": 7}',
    '{"pattern": ' + "[" * 5000 + "]" * 5000 + "}", '{"options": ' + '{"a":' * 3000 + "1" + "}" * 3000 + "}",
])
def test_malformed_bodies_are_422_not_500(client, body):
    r = client.post("/api/validate", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["problems"], r.text


def test_nested_pattern_file_and_options_field_are_422(client):
    deep = "[" * 5000 + "]" * 5000
    r = client.post("/api/validate", files={"pattern": ("p.json", deep, "application/json")})
    assert r.status_code == 422 and "nested" in r.json()["problems"][0]["text"]
    r = client.post("/api/validate", files={"pattern": ("p.json", json.dumps(tiny_pattern()), "application/json")},
                    data={"options": deep})
    assert r.status_code == 422 and any(p["field"] == "options" for p in r.json()["problems"])


def test_huge_paging_numbers_are_422(client):
    for q in ("offset=9223372036854775808", "offset=-1", "limit=100000", "offset=1e3"):
        r = client.get(f"/api/jobs?{q}")
        assert r.status_code == 422 and r.json()["problems"], q


def test_a_body_without_length_is_cut_off_at_the_limit(client):
    sent = {"n": 0}

    def chunks():  # streamed (chunked transfer, no Content-Length): the service stops reading at the limit
        for _ in range(2000):
            sent["n"] += 1
            yield b" " * 65536

    r = client.post("/api/jobs", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and "over the limit" in r.json()["detail"]
    assert client.post("/api/jobs", content=b"{}", headers={"content-type": "application/json",
                                                             "content-length": "999999999"}).status_code == 413


def test_validation_budget_stops_the_work():
    async def run(fn, **kw):
        return await sandbox.run_bounded(fn, **kw)

    t0 = time.perf_counter()
    with pytest.raises(sandbox.BudgetExceeded, match="CPU time"):
        asyncio.run(run(_spin, cpu_s=1, wall_s=30))
    assert time.perf_counter() - t0 < 15
    with pytest.raises(sandbox.BudgetExceeded, match="wall time"):
        asyncio.run(_sleep_in_child())
    assert asyncio.run(run(_square, cpu_s=5, wall_s=30)) == 49


def test_validation_stops_when_the_client_leaves(tmp_path):
    pidfile = tmp_path / "pid"

    async def gone() -> bool:
        return pidfile.exists()  # the client "leaves" once the child is running

    with pytest.raises(sandbox.ClientGone):
        asyncio.run(sandbox.run_bounded(_write_pid_and_sleep, str(pidfile), cpu_s=30, wall_s=60, disconnected=gone))
    pid = int(pidfile.read_text())
    for _ in range(100):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        raise AssertionError(f"validation process {pid} still runs after the client left")


async def _sleep_in_child():
    return await sandbox.run_bounded(time.sleep, 5.0, cpu_s=5, wall_s=0.5)


def _spin() -> None:
    while True:
        pass


def _square() -> int:
    return 7 * 7


def _write_pid_and_sleep(path: str) -> None:
    with open(path + ".part", "w") as fh:
        fh.write(str(os.getpid()))
    os.replace(path + ".part", path)
    time.sleep(60)
