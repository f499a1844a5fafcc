"""engine.body: mesh loading, signed distance field, cache and the collision kernels.

One SDF build of the default mannequin (~3-4 s on 2 cores) is shared by the module; everything
else uses a small icosphere, whose exact distance is known analytically.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from engine import body as B

R = 0.1  # icosphere radius, m


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    """A private SDF cache for the whole module (SEAMSIM_CACHE_DIR), never the user's."""
    d = tmp_path_factory.mktemp("sdf_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SEAMSIM_CACHE_DIR", str(d))
        yield d


@pytest.fixture(scope="module")
def default_body(cache_dir):
    t0 = time.perf_counter()
    body = B.load_body("default")
    return body, time.perf_counter() - t0


@pytest.fixture(scope="module")
def sphere_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("meshes") / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=4, radius=R).export(path)
    return path


@pytest.fixture(scope="module")
def sphere(cache_dir, sphere_path):
    return B.load_body(sphere_path)


def _sphere_polyhedral_gap() -> float:
    """How far the icosphere's faces sit inside the true sphere (the deepest face centre)."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=R)
    return float(R - np.linalg.norm(m.triangles_center, axis=1).min())


def _near_surface_points(body, rng, n, offset):
    """Points on the mesh moved by up to +-offset along the face normal."""
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    pts, fi = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(1 << 31)))
    return pts + mesh.face_normals[fi] * rng.uniform(-offset, offset, size=(n, 1))


def _shell_points(rng, n, r_lo, r_hi):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(r_lo, r_hi, size=(n, 1))


# ---------------------------------------------------------------------------------------------
# SDF values


def test_sphere_sdf_sign_and_value(sphere):
    body = sphere
    assert body.name == "sphere" and body.watertight
    assert body.sdf.dtype == np.float32 and body.faces.dtype == np.int32
    assert body.origin.shape == (3,) and body.spacing == pytest.approx(B.SPACING)
    # grid covers bbox + >= 5 cm margin
    assert np.all(body.origin <= body.vertices.min(0) - 0.05)
    assert np.all(body.grid_max >= body.vertices.max(0) + 0.05)

    rng = np.random.default_rng(0)
    # exact band: every node of the cell is exact while |d| < BAND - sqrt(3) h (2.1 cm)
    p = _shell_points(rng, 20_000, R - 0.02, R + 0.02)
    phi, grad = body.sample(p)
    r = np.linalg.norm(p, axis=1)
    exact = r - R
    # bound: the polyhedron lies up to `gap` inside the sphere (+0.26 mm for subdivisions=4),
    # trilinear error on a smooth sphere ~ h^2 / (8 R) ~ 0.03 mm, float32 storage ~ 1e-8 m.
    gap = _sphere_polyhedral_gap()
    err = phi - exact
    # the polyhedron is inside the sphere, so its distance is larger outside, smaller inside
    assert np.all(err >= -1e-4) and np.all(err <= gap + 1e-4), (err.min(), err.max(), gap)
    assert np.abs(err).max() < 1e-3
    far = np.abs(exact) > gap + 2e-4
    assert np.all(np.sign(phi[far]) == np.sign(exact[far]))
    # gradient = radial direction
    cos = np.sum(grad * p / r[:, None], axis=1)
    assert cos.min() > 0.99

    # deep inside and far outside (beyond the exact band) keep the right sign and rough value
    phi_c, _ = body.sample(np.zeros((1, 3)))
    assert phi_c[0] == pytest.approx(-R, abs=0.02)
    p_out = _shell_points(rng, 2000, R + 0.04, R + 0.07)
    phi_o, _ = body.sample(p_out)
    assert np.all(phi_o >= B.BAND - 2e-3)


def test_sample_outside_grid_is_positive_and_points_outward(sphere):
    p = np.array([[5.0, 0.0, 0.0], [0.0, -3.0, 0.0], [1.0, 1.0, 1.0]])
    phi, grad = sphere.sample(p)
    assert np.all(phi > np.linalg.norm(p, axis=1) - R - 0.2)
    assert np.all(phi >= np.linalg.norm(p, axis=1) - R - 1e-9 - 0.1)
    assert np.all(np.sum(grad * p, axis=1) > 0)
    assert np.allclose(np.linalg.norm(grad, axis=1), 1.0)


def _trilinear_reference(sdf, origin, h, p):
    """numpy's trilinear value and interpolant gradient at points p (the kernel's formulas, written
    once more), and outside the grid box: the clamped value + the distance to the box, the unit
    direction away from it."""
    n = np.array(sdf.shape)
    u = (p - origin) / h
    c = np.clip(np.nan_to_num(u), 0.0, n - 1.0)
    i = np.minimum(c.astype(np.int64), n - 2)
    f = c - i
    C = np.stack([[[sdf[i[:, 0] + a, i[:, 1] + b, i[:, 2] + d].astype(np.float64) for d in (0, 1)]
                   for b in (0, 1)] for a in (0, 1)])  # C[a, b, d, point]
    fx, fy, fz = f.T
    lx = C[0] + (C[1] - C[0]) * fx  # [b, d]
    ly = lx[0] + (lx[1] - lx[0]) * fy  # [d]
    phi = ly[0] + (ly[1] - ly[0]) * fz
    dx = C[1] - C[0]
    gx = (dx[0, 0] + (dx[1, 0] - dx[0, 0]) * fy) * (1 - fz) + (dx[0, 1] + (dx[1, 1] - dx[0, 1]) * fy) * fz
    gy = (lx[1, 0] - lx[0, 0]) * (1 - fz) + (lx[1, 1] - lx[0, 1]) * fz
    gz = ly[1] - ly[0]
    g = np.stack([gx, gy, gz], axis=1) / h
    off = (u - c) * h
    out = np.linalg.norm(off, axis=1)
    o = out > 0
    phi[o] += out[o]
    g[o] = off[o] / out[o, None]
    return phi, g / np.linalg.norm(g, axis=1, keepdims=True)


def test_sample_matches_a_reference_trilinear_inside_and_outside_the_grid(sphere):
    """The raw sample (value and gradient) is trilinear interpolation of the stored field inside the
    grid and the clamped value + the distance to the box outside it, at random points in, across
    and beyond the grid box (the inside test returns before the out-of-box distance is computed)."""
    rng = np.random.default_rng(11)
    lo, hi = sphere.origin, sphere.grid_max
    span = hi - lo
    p = np.concatenate([rng.uniform(lo, hi, (3000, 3)), rng.uniform(lo - 0.2 * span, hi + 0.2 * span, (3000, 3)),
                        _shell_points(rng, 3000, R - 0.01, R + 0.01)])
    phi, grad = sphere.sample(p)
    ref_phi, ref_grad = _trilinear_reference(sphere.sdf, sphere.origin, sphere.spacing, p)
    assert np.allclose(phi, ref_phi, rtol=0, atol=1e-9)
    assert np.allclose(grad, ref_grad, rtol=0, atol=1e-6)
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    assert 2000 < inside.sum() < len(p) - 1000  # both branches ran
    # inside the grid the full sample's value is sdf_value's, bit for bit (collide_body_serial's test)
    vals = np.array([B.sdf_value(sphere.sdf, sphere.origin, sphere.inv_h, *q) for q in p[inside][:500]])
    assert np.array_equal(vals, phi[inside][:500])


def test_nan_positions_do_not_crash(sphere):
    x = np.array([[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [-np.inf, np.nan, 1.0]])
    v = np.zeros_like(x)
    phi, _ = sphere.sample(x)  # no out-of-bounds read; values are meaningless but defined
    assert phi.shape == (3,)
    _collide(sphere, x, v)
    B.penetration(x, sphere.sdf, sphere.origin, sphere.inv_h, 1e-4)


def test_default_body_matches_exact_distance(default_body):
    import igl

    body, _ = default_body
    assert body.name == "default" and body.watertight
    assert len(body.faces) == 26_756
    assert body.vertices.max(0)[1] - body.vertices.min(0)[1] == pytest.approx(1.666, abs=0.01)
    assert len(body.content_hash) == 64

    rng = np.random.default_rng(1)
    V, F = body.vertices, body.faces.astype(np.int64)
    st = igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
    # near the surface: random surface points pushed up to 2 cm along the normal (both sides)
    p = _near_surface_points(body, rng, 20_000, 0.02)
    exact = igl.signed_distance(p, V, F, st)[0]
    phi, _ = body.sample(p)
    near = np.abs(exact) < 0.02
    err = np.abs(phi - exact)[near]
    # documented in engine/body.py (h = 5 mm): mean ~0.07 mm, p99 ~0.5 mm, max ~2-3 mm at creases
    assert near.sum() > 15_000
    assert err.mean() < 1.5e-4, err.mean()
    assert np.percentile(err, 99) < 1e-3
    assert err.max() < 0.6 * body.spacing
    # everywhere in the grid: the sign is right wherever |d| exceeds the interpolation error
    lo, hi = body.origin, body.grid_max
    q = rng.uniform(lo, hi, size=(20_000, 3))
    exact_q = igl.signed_distance(q, V, F, st)[0]
    phi_q, _ = body.sample(q)
    far = np.abs(exact_q) >= 0.005
    assert np.all(np.sign(phi_q[far]) == np.sign(exact_q[far]))
    assert np.all(np.abs(phi_q[far]) >= np.minimum(np.abs(exact_q[far]), B.BAND) - 3e-3)


# ---------------------------------------------------------------------------------------------
# Cache


def test_cache_hit_same_array_and_faster(default_body, cache_dir):
    body, cold_s = default_body
    assert not body.from_cache
    assert list(cache_dir.glob("sdf_*.npz"))
    t0 = time.perf_counter()
    again = B.load_body("default")
    warm_s = time.perf_counter() - t0
    assert again.from_cache
    assert again.content_hash == body.content_hash
    assert np.array_equal(again.sdf, body.sdf)
    assert np.array_equal(again.origin, body.origin) and again.spacing == body.spacing
    assert warm_s < cold_s / 3, (warm_s, cold_s)


@pytest.mark.parametrize("damage", ["garbage", "truncate", "flip"])
def test_corrupt_cache_is_rebuilt(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("SEAMSIM_CACHE_DIR", str(tmp_path / "cache"))
    sphere_path = tmp_path / "small.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=0.05).export(sphere_path)
    sphere = B.load_body(sphere_path, spacing=0.01)  # coarse: this test is about the file
    assert not sphere.from_cache
    files = list((tmp_path / "cache").glob("sdf_*.npz"))
    assert len(files) == 1 and not list((tmp_path / "cache").glob("*.tmp"))
    f = files[0]
    data = bytearray(f.read_bytes())
    if damage == "garbage":
        f.write_bytes(b"not a cache file")
    elif damage == "truncate":
        f.write_bytes(bytes(data[: len(data) // 2]))
    else:  # flip bytes inside the array payload: caught by the zip CRC
        mid = len(data) // 2
        data[mid:mid + 8] = bytes(b ^ 0xFF for b in data[mid:mid + 8])
        f.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match="corrupt SDF cache"):
        rebuilt = B.load_body(sphere_path, spacing=0.01)
    assert not rebuilt.from_cache
    assert np.array_equal(rebuilt.sdf, sphere.sdf)
    again = B.load_body(sphere_path, spacing=0.01)
    assert again.from_cache and np.array_equal(again.sdf, sphere.sdf)  # rewritten file is good


# ---------------------------------------------------------------------------------------------
# Collision kernels


def _collide(body, x, v, skin=0.002, mu_s=0.5, mu_k=0.3, dt=1e-3, inv_mass=None):
    n = len(x)
    im = np.ones(n) if inv_mass is None else inv_mass
    active = np.zeros(n, dtype=np.uint8)
    nc = B.collide_body(x, v, im, body.sdf, body.origin, body.inv_h, skin, mu_s, mu_k, dt, active)
    return nc, active


def test_collide_pushes_out_and_cancels_inward_velocity(sphere):
    rng = np.random.default_rng(2)
    skin = 0.002
    x0 = _shell_points(rng, 5000, R - 0.02, R + 0.01)
    v0 = rng.normal(size=x0.shape)
    x, v = x0.copy(), v0.copy()
    im = np.ones(len(x))
    im[:10] = 0.0  # pinned particles are never touched
    nc, active = _collide(sphere, x, v, skin=skin, inv_mass=im)

    phi0, _ = sphere.sample(x0)
    expected = (phi0 < skin) & (im > 0)
    assert nc == expected.sum() == active.sum()
    assert np.array_equal(active.astype(bool), expected)
    assert np.array_equal(x[:10], x0[:10]) and np.array_equal(v[:10], v0[:10])

    phi, n = sphere.sample(x)
    assert phi[im > 0].min() >= skin - 1e-6  # no particle left below the skin
    moved = expected
    assert np.allclose(x[~moved], x0[~moved]) and np.allclose(v[~moved], v0[~moved])
    vn = np.sum(v * n, axis=1)
    assert vn[moved].min() >= -1e-9  # inward normal velocity removed
    # outward normal velocity is kept
    vn0 = np.sum(v0 * n, axis=1)
    keep = moved & (vn0 > 0.1)
    assert np.allclose(vn[keep], vn0[keep], atol=0.05)

    free = im > 0
    pen_depth, pen_count = B.penetration(x[free], sphere.sdf, sphere.origin, sphere.inv_h, 1e-5)
    assert pen_count == 0 and pen_depth == 0.0
    pen_depth, pen_count = B.penetration(x0, sphere.sdf, sphere.origin, sphere.inv_h, 1e-5)
    assert pen_count == np.sum(phi0 < -1e-5) and pen_depth == pytest.approx(-phi0.min())


def test_collide_is_deterministic(sphere):
    rng = np.random.default_rng(3)
    x0 = _shell_points(rng, 20_000, R - 0.01, R + 0.005)
    v0 = rng.normal(size=x0.shape)
    a = (x0.copy(), v0.copy())
    b = (x0.copy(), v0.copy())
    _collide(sphere, *a)
    _collide(sphere, *b)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c = (x0.copy(), v0.copy())
    active = np.zeros(len(x0), dtype=np.uint8)
    B.collide_body_serial(*c, np.ones(len(x0)), sphere.sdf, sphere.origin, sphere.inv_h,
                          0.002, 0.5, 0.3, 1e-3, active, np.zeros_like(x0), np.full(len(x0), -1.0),
                          sphere.lipschitz, B.NEAR_LIMIT)
    assert np.array_equal(a[0], c[0]) and np.array_equal(a[1], c[1])


def test_serial_kernel_with_clearance_cache_matches_uncached_over_steps(sphere):
    """collide_body_serial (clearance cache, no resample of a contact's value) gives the uncached
    parallel kernel's positions, velocities and contact set bit for bit over several moving steps."""
    rng = np.random.default_rng(5)
    x0 = _shell_points(rng, 5_000, R - 0.005, R + 0.03)
    v0 = -0.3 * x0 / np.linalg.norm(x0, axis=1, keepdims=True) + 0.1 * rng.normal(size=x0.shape)
    im = np.ones(len(x0))
    im[::7] = 0.0  # pinned particles are left alone by both
    a = [x0.copy(), v0.copy()]
    c = [x0.copy(), v0.copy()]
    act_a, act_c = np.zeros(len(x0), np.uint8), np.zeros(len(x0), np.uint8)
    x_ref, clear = np.zeros_like(x0), np.full(len(x0), -1.0)
    dt, hits = 2e-3, 0
    for _ in range(12):
        for s in (a, c):
            s[0] += dt * s[1] * im[:, None]
        na = B.collide_body(a[0], a[1], im, sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 0.5, 0.3, dt, act_a)
        nc = B.collide_body_serial(c[0], c[1], im, sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 0.5, 0.3, dt,
                                   act_c, x_ref, clear, sphere.lipschitz, B.NEAR_LIMIT)
        assert na == nc and np.array_equal(act_a, act_c)
        assert np.array_equal(a[0], c[0]) and np.array_equal(a[1], c[1])
        hits += nc
    assert hits > 1000 and (clear > 0).sum() > 100  # both paths (contacts and cached skips) ran


def test_live_walk_matches_the_full_walk_over_steps(sphere):
    """collide_body_live over the fabric nodes only gives collide_body_serial's walk over every node
    bit for bit (positions, velocities, contact counts and flags), dead nodes (inverse mass 0, as an
    atlas's) left untouched, with a live list longer than one block."""
    rng = np.random.default_rng(9)
    x0 = _shell_points(rng, 6_000, R - 0.005, R + 0.03)
    v0 = -0.3 * x0 / np.linalg.norm(x0, axis=1, keepdims=True) + 0.1 * rng.normal(size=x0.shape)
    im = np.where(rng.random(len(x0)) < 0.3, 1.0, 0.0)  # 70 % dead, scattered as an atlas's gaps
    live = np.flatnonzero(im > 0)
    assert len(live) > 2 * B.CONTACT_BLOCK
    runs = [[x0.copy(), v0.copy(), np.zeros(len(x0), np.uint8), np.zeros_like(x0), np.full(len(x0), -1.0)]
            for _ in range(2)]
    dt, hits = 2e-3, 0
    for _ in range(10):
        for s in runs:
            s[0] += dt * s[1] * im[:, None]
        full, part = runs
        na = B.collide_body_serial(full[0], full[1], im, sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 0.5, 0.3,
                                   dt, full[2], full[3], full[4], sphere.lipschitz, B.NEAR_LIMIT)
        nb = B.collide_body_live(part[0], part[1], im, sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 0.5, 0.3, dt,
                                 part[2], part[3], part[4], sphere.lipschitz, B.NEAR_LIMIT, np.zeros((0, 4)), 0.0,
                                 live)
        assert na == nb and np.array_equal(full[2], part[2])
        assert np.array_equal(full[0], part[0]) and np.array_equal(full[1], part[1])
        hits += nb
    assert hits > 500
    dead = im == 0
    assert np.array_equal(runs[1][0][dead], x0[dead]) and not runs[1][2][dead].any()


def _plane_run(sphere, plane_r, steps=40):
    """Particles resting on the sphere under an inward pull, stepped with collide_body_planes: the
    final state, the contacts per step and the plane cache."""
    rng = np.random.default_rng(8)
    x = _shell_points(rng, 2_000, R + 0.0015, R + 0.0025)
    nrm = x / np.linalg.norm(x, axis=1, keepdims=True)
    v = -0.05 * nrm + 0.01 * rng.normal(size=x.shape)
    im = np.ones(len(x))
    act, x_ref, clear = np.zeros(len(x), np.uint8), np.zeros_like(x), np.full(len(x), -1.0)
    plane = np.full((len(x), 4), -1.0)
    dt, counts = 1e-3, []
    for _ in range(steps):
        v -= dt * 2.0 * nrm  # pressed onto the skin, as gravity presses cloth
        x += dt * v
        counts.append(B.collide_body_planes(x, v, im, sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 0.5, 0.3, dt,
                                            act, x_ref, clear, sphere.lipschitz, B.NEAR_LIMIT, plane, plane_r))
    return x, v, counts, plane


def test_contact_planes_off_are_the_serial_kernel_bit_for_bit(sphere):
    rng = np.random.default_rng(6)
    x0 = _shell_points(rng, 3_000, R - 0.004, R + 0.02)
    v0 = rng.normal(size=x0.shape)
    outs = []
    for planes in (False, True):
        x, v = x0.copy(), v0.copy()
        act, x_ref, clear = np.zeros(len(x0), np.uint8), np.zeros_like(x0), np.full(len(x0), -1.0)
        args = (x, v, np.ones(len(x0)), sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 0.5, 0.3, 1e-3, act, x_ref,
                clear, sphere.lipschitz, B.NEAR_LIMIT)
        for _ in range(3):
            x += 1e-3 * v
            n = B.collide_body_planes(*args, np.full((len(x0), 4), -1.0), 0.0) if planes else \
                B.collide_body_serial(*args)
        outs.append((x, v, act.copy(), n))
    assert np.array_equal(outs[0][0], outs[1][0]) and np.array_equal(outs[0][1], outs[1][1])
    assert np.array_equal(outs[0][2], outs[1][2]) and outs[0][3] == outs[1][3] > 0


def test_contact_planes_answer_resting_contacts_close_to_the_field(sphere):
    """With the plane cache resting contacts keep their planes (no field sample) and end within a few
    micrometres of the sampled kernel's positions, on the skin, none below it."""
    xa, va, ca, _ = _plane_run(sphere, 0.0)
    xb, vb, cb, plane = _plane_run(sphere, 5e-4)
    assert (plane[:, 3] >= 0).sum() > 1000  # planes were kept
    assert abs(ca[-1] - cb[-1]) <= 0.02 * ca[-1] and ca[-1] > 1000
    assert np.abs(np.linalg.norm(xa - xb, axis=1)).max() < 5e-5
    phi, _ = sphere.sample(xb)
    assert phi.min() >= 0.002 - 2e-5


def test_contact_planes_kept_only_for_stuck_contacts_under_friction(sphere):
    """A contact sliding under friction is sampled again the next step (no plane kept); without
    friction (sewing) its plane is kept."""
    for mu, kept in ((0.3, False), (0.0, True)):
        x, v = _tangent_setup(sphere, speed_t=1.0)
        act, x_ref, clear, plane = np.zeros(1, np.uint8), np.zeros_like(x), np.full(1, -1.0), np.full((1, 4), -1.0)
        for _ in range(3):
            x += 1e-4 * v
            n = B.collide_body_planes(x, v, np.ones(1), sphere.sdf, sphere.origin, sphere.inv_h, 0.002, 1.2 * mu,
                                      mu, 1e-3, act, x_ref, clear, sphere.lipschitz, B.NEAR_LIMIT, plane, 5e-4)
            assert n == 1 and (plane[0, 3] >= 0) == kept


def _tangent_setup(sphere, speed_t, speed_n=0.05, depth=1e-4, skin=0.002):
    """One particle on the +x side, slightly below the skin, moving in at speed_n along the field's
    normal there (a facet's, not exactly +x) and tangentially (+y, made normal to it) at speed_t."""
    x = np.array([[R + skin - depth, 0.0, 0.0]])
    _, n = sphere.sample(x)
    t = np.array([0.0, 1.0, 0.0]) - n[0, 1] * n[0]
    v = (-speed_n * n[0] + speed_t * t / np.linalg.norm(t))[None, :]
    return x, v


def test_static_friction_sticks_slow_slide(sphere):
    x, v = _tangent_setup(sphere, speed_t=0.01)
    # dvn = 0.05 (the inward speed cancelled) -> static limit 0.5 * 0.05 = 0.025 > 0.01
    nc, _ = _collide(sphere, x, v, mu_s=0.5, mu_k=0.3)
    assert nc == 1
    assert np.linalg.norm(v) < 1e-9


def test_kinetic_friction_slows_fast_slide(sphere):
    x, v = _tangent_setup(sphere, speed_t=1.0)
    nc, _ = _collide(sphere, x, v, mu_s=0.5, mu_k=0.3)
    assert nc == 1
    phi, n = sphere.sample(x)
    vt = v[0] - np.dot(v[0], n[0]) * n[0]
    # |vt| = 1 * (1 - 0.3 * 0.05 / 1) = 0.985: the normal impulse is the inward speed, counted once
    # (the 0.1 mm depth is not a second impulse)
    assert np.linalg.norm(vt) == pytest.approx(0.985, abs=2e-3)
    assert np.dot(v[0], n[0]) >= -1e-12


def test_collide_on_default_body_never_leaves_particles_inside(default_body):
    body, _ = default_body
    rng = np.random.default_rng(4)
    x = _near_surface_points(body, rng, 10_000, 0.01)
    v = rng.normal(size=x.shape)
    skin = 0.003
    nc, active = _collide(body, x, v, skin=skin)
    assert nc > 1000
    phi, _ = body.sample(x)
    assert phi.min() > 0.0  # nothing inside, even in creases
    # in gaps narrower than 2 * skin (between toes and fingers) the skin cannot be reached
    assert np.mean(phi < skin - 1e-6) < 2e-3


def test_penetration_counts(sphere):
    x = np.array([[0.0, 0.0, R - 0.01], [0.0, 0.0, R - 0.001], [0.0, 0.0, R + 0.01]])
    depth, count = B.penetration(x, sphere.sdf, sphere.origin, sphere.inv_h, 0.005)
    assert depth == pytest.approx(0.01, abs=5e-4)
    assert count == 1


# ---------------------------------------------------------------------------------------------
# Loading and errors


def test_none_spec_gives_no_body():
    assert B.load_body(None) is None
    assert B.load_body("none") is None
    assert B.load_body("None") is None


def test_read_mesh_parses_a_file_once_until_it_changes(tmp_path):
    path = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=1, radius=0.05).export(path)
    V1, F1 = B.read_mesh(path)
    V1[:] = 0.0  # the caller's arrays are its own: the memo keeps the file's
    V2, F2 = B.read_mesh(path)
    assert len(V2) == 42 and np.ptp(V2[:, 0]) > 0.09 and np.array_equal(F1, F2)
    trimesh.creation.icosphere(subdivisions=2, radius=0.05).export(path)  # a new file: parsed again
    V3, _ = B.read_mesh(path)
    assert len(V3) == 162


def test_missing_file_is_a_clear_error(tmp_path):
    missing = tmp_path / "nobody.obj"
    with pytest.raises(ValueError, match="nobody.obj"):
        B.load_body(missing)


@pytest.mark.parametrize("name, content", [("notes.txt", b"hello, not a mesh\n"),
                                           ("fake.obj", b"this is not an obj\n"),
                                           ("fake.stl", b"\x00\x01\x02garbage")])
def test_non_mesh_file_is_a_clear_error(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError, match=name):
        B.load_body(path)


def test_bad_geometry_errors():
    m = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    V = np.array(m.vertices)
    with pytest.raises(ValueError, match="metres"):
        B.body_from_arrays(V * 1000.0, m.faces, name="huge")  # millimetres
    V[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        B.body_from_arrays(V, m.faces, name="nan")
    with pytest.raises(ValueError, match="no triangles"):
        B.body_from_arrays(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), name="empty")


def test_stl_with_split_vertices_is_merged_and_watertight(cache_dir, tmp_path):
    path = tmp_path / "sphere.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=0.05).export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "not watertight" warning
        body = B.load_body(path)
    assert body.watertight
    phi, _ = body.sample(np.array([[0.0, 0.0, 0.06], [0.0, 0.0, 0.04]]))
    assert phi[0] == pytest.approx(0.01, abs=1e-3) and phi[1] == pytest.approx(-0.01, abs=1e-3)


def test_open_mesh_is_repaired(cache_dir, tmp_path):
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    m.update_faces(~np.any(m.faces == 0, axis=1))  # punch a hole: the fan of triangles around vertex 0
    assert not m.is_watertight
    path = tmp_path / "open.ply"
    m.export(path)
    with pytest.warns(UserWarning, match="not watertight and was repaired .*1 hole filled"):
        body = B.load_body(path)
    assert body.repaired and body.field_report()["repaired"] == body.repaired
    assert B.is_watertight(body.faces.astype(np.int64))
    phi, _ = body.sample(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.08]]))
    assert phi[0] < -0.04 and phi[1] == pytest.approx(0.03, abs=2e-3)


def test_open_meshes_that_cannot_be_repaired_are_refused(cache_dir):
    # three triangles on one edge (non-manifold): no loop to fill
    V = np.array([[0, 0, 0], [0.1, 0, 0], [0.05, 0.1, 0], [0.05, -0.1, 0], [0.05, 0, 0.1]], float)
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(ValueError, match="book.*not watertight and cannot be repaired"):
        B.body_from_arrays(V, F, name="book")
    # a flat sheet is one loop: "repaired" into a closed double sheet it would enclose nothing
    sheet = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    sheet.update_faces(sheet.face_normals[:, 2] > 0.5)  # the top face only
    with pytest.raises(ValueError, match="sheet.*encloses no volume"):
        B.body_from_arrays(sheet.vertices, sheet.faces, name="sheet")


def test_glb_and_inside_out_meshes(cache_dir, tmp_path):
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    path = tmp_path / "ball.glb"
    m.export(path)
    body = B.load_body(path)
    assert body.name == "ball" and body.watertight
    probe = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.07]])
    phi, _ = body.sample(probe)
    assert phi[0] < -0.04 and phi[1] == pytest.approx(0.02, abs=1e-3)

    with pytest.warns(UserWarning, match="inside out"):
        flipped = B.body_from_arrays(m.vertices, m.faces[:, ::-1], name="flipped")
    phi_f, _ = flipped.sample(probe)
    assert np.allclose(phi_f, phi, atol=1e-6)


def test_bad_spacing_is_rejected():
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    with pytest.raises(ValueError, match="spacing"):
        B.body_from_arrays(m.vertices, m.faces, spacing=-1.0)


# ---------------------------------------------------------------------------------------------
# Sign from the winding number: self-intersecting meshes and every body we know


def _two_overlapping_spheres():
    """One mesh made of two spheres (r = 5 cm, centres 6 cm apart) that run through each other:
    each sphere's skin inside the other is buried (a body's arm pushed into its torso)."""
    a = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    b = a.copy()
    b.apply_translation([0.06, 0.0, 0.0])
    return np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + len(a.vertices)])


def _field_vs_winding_number(body, P):
    """(points counted, disagreements): the field's sign against libigl's exact winding number
    where |phi| exceeds the interpolation error (0.6 h)."""
    import igl

    phi, _ = body.sample(P)
    sure = np.abs(phi) > 0.6 * body.spacing
    w = igl.winding_number(body.vertices, body.faces.astype(np.int64), np.ascontiguousarray(P[sure]))
    return int(sure.sum()), int(((w > 0.5) != (phi[sure] < 0)).sum())


def test_self_intersecting_mesh_sign_from_winding_number(cache_dir):
    V, F = _two_overlapping_spheres()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a good field: no warning
        body = B.body_from_arrays(V, F, name="twins")
    rep = body.field_report()
    assert rep["buried_faces"] > 50 and rep["sign_disagreements"] == 0 and rep["sign_checked"] > 2000
    assert body.lipschitz < 1.74 and not body.warnings
    rng = np.random.default_rng(3)
    n, bad = _field_vs_winding_number(body, rng.uniform([-0.07, -0.07, -0.07], [0.13, 0.07, 0.07], (20_000, 3)))
    assert n > 15_000 and bad == 0
    # inside the lens: (1.2, 0, 0) cm is 0.2 cm from the other sphere's buried skin (the
    # pseudonormal sign read it as 0.2 cm outside) but 4.39 cm from the union's real skin, the
    # circle (x = 3 cm, radius 4 cm) where the two skins meet; the lens centre is 4 cm from it.
    # (The polyhedra's circle lies up to ~2 mm off the spheres'.)
    phi, _ = body.sample(np.array([[0.012, 0.0, 0.0], [0.03, 0.0, 0.0]]))
    assert phi == pytest.approx([-np.hypot(0.018, 0.04), -0.040], abs=2.5e-3)


def test_field_check_refuses_the_pseudonormal_sign_on_a_self_intersecting_mesh(cache_dir, monkeypatch):
    """The field check catches the old bug: with the sign taken from the pseudonormal of the
    nearest face, the buried skin flips the inside of the lens to outside."""
    import igl

    class Pseudonormal(B._SolidDistance):
        def __call__(self, P):
            st = igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
            return igl.signed_distance(np.ascontiguousarray(P), self.V, self.F, st)[0]

    monkeypatch.setattr(B, "_SolidDistance", Pseudonormal)
    V, F = _two_overlapping_spheres()
    with pytest.raises(ValueError, match="twins: its distance field puts .* on the wrong side"):
        B.body_from_arrays(V, F, name="twins", use_cache=False)


def test_suspicious_field_warns():
    V, F = _two_overlapping_spheres()
    body = B.body_from_arrays(V, F, name="twins", use_cache=False)
    i, j, k = np.argwhere((body.sdf > 0.002) & (body.sdf < 0.01))[0]
    body.sdf[i, j, k] = 0.05  # a jump of 4+ cm next to the skin (as the old shoulder): the slope bound sees it
    body._lipschitz = None
    body.check = {"sign_checked": 1000, "sign_disagreements": 3}
    msgs = body.warnings
    assert any("slope bound" in m for m in msgs) and any("3 of 1000" in m for m in msgs)


BODIES = Path(__file__).parent / "data" / "bodies"


@pytest.mark.parametrize("name", ["default", "garmentcode_mean_all", "anny_notoes_collapse10pc"])
def test_every_body_field_sign_matches_winding_number(cache_dir, default_body, name):
    """The sign is right for every body we have, by libigl's exact winding number: uniform points
    over the grid and points within 2 cm of the skin. GarmentCode's mean_all body self-intersects
    at the left shoulder (the region the pseudonormal sign put ~3 cm outside)."""
    body = default_body[0] if name == "default" else B.load_body(BODIES / f"{name}.obj")
    rng = np.random.default_rng(7)
    P = np.concatenate([rng.uniform(body.origin, body.grid_max, (6000, 3)),
                        _near_surface_points(body, rng, 6000, 0.02)])
    n, bad = _field_vs_winding_number(body, P)
    assert n > 9000 and bad == 0
    assert body.lipschitz < 1.74 and not body.warnings
    assert body.check["sign_disagreements"] == 0
    if name == "garmentcode_mean_all":
        assert body.check["buried_faces"] > 0
        # inside the left shoulder, where the old field read ~30 mm outside
        phi, _ = body.sample(np.array([[0.136, 1.3285, -0.0005], [0.150, 1.321, 0.0008]]))
        assert np.all(phi < -0.02), phi


def _trough():
    """A 20 cm prism whose top is a 90-degree V valley along z (crease at x = y = 0)."""
    P2 = np.array([(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (0.0, 0.0), (-0.1, 0.1)])
    V = np.concatenate([np.c_[P2, np.zeros(5)], np.c_[P2, np.full(5, 0.2)]])
    cap = [(0, 1, 3), (1, 2, 3), (0, 3, 4)]
    F = [(a, c, b) for a, b, c in cap] + [(a + 5, b + 5, c + 5) for a, b, c in cap]
    for i in range(5):
        j = (i + 1) % 5
        F += [(i, j, j + 5), (i, j + 5, i + 5)]
    m = trimesh.Trimesh(V, np.array(F), process=True)
    trimesh.repair.fix_normals(m)
    return B.body_from_arrays(m.vertices, m.faces, name="trough")


def test_particle_pressed_into_a_crease_comes_to_rest(cache_dir):
    """A particle driven into a concave crease (the back of an armpit) by a steady force, without
    friction, stops there and keeps no velocity: its velocity is what it really moves. The old
    response (cancel the inward normal velocity only) left it ~0.9 m/s while it stood still,
    growing with the force (a seam pull doubling: 24 -> 61 m/s on a GarmentCode shirt)."""
    body = _trough()
    x = np.array([[0.003, 0.02, 0.1]])
    v = np.zeros((1, 3))
    act = np.zeros(1, np.uint8)
    h, acc = 2e-5, np.array([30.0, -300.0, 0.0])
    for k in range(10_000):
        v += h * acc
        x += h * v
        B.collide_body(x, v, np.ones(1), body.sdf, body.origin, body.inv_h, 0.004, 0.0, 0.0, h, act)
        if k == 7_999:
            x_mid = x.copy()
    assert act[0] == 1
    assert abs(x[0, 0]) < 1e-3 and x[0, 1] == pytest.approx(0.004 * np.sqrt(2), abs=1e-3)  # in the crease, skin off both walls
    assert np.linalg.norm(x - x_mid) < 1e-6
    assert np.linalg.norm(v) < 1e-6


def _slope_field(theta: float, spacing: float = 0.01, half: float = 0.12):
    """The signed distance to the plane through the origin with normal (-sin, cos, 0): a slope
    rising towards -x at angle theta, as run_steps' body group expects (float32 grid)."""
    g = np.arange(-half, half + spacing / 2, spacing)
    X, Y = np.meshgrid(g, g, indexing="ij")
    phi = -np.sin(theta) * X + np.cos(theta) * Y
    sdf = np.repeat(phi[:, :, None], len(g), axis=2).astype(np.float32)
    return sdf, np.array([-half] * 3), 1.0 / spacing, np.array([-np.sin(theta), np.cos(theta), 0.0])


def _on_slope(theta, mu_k, mu_s, h=4e-5, t=0.2, g=9.81, skin=0.004):
    """A particle let go on the slope under gravity (leapfrog + collide_body each step); returns its
    displacement along the slope (down is +) and its speed there at the end."""
    sdf, origin, inv_h, n = _slope_field(theta)
    up = np.array([np.cos(theta), np.sin(theta), 0.0])  # along the slope, uphill
    x = (skin * n)[None, :].copy()
    v = np.zeros((1, 3))
    act = np.zeros(1, np.uint8)
    for _ in range(int(round(t / h))):
        v[0, 1] -= h * g
        x += h * v
        B.collide_body(x, v, np.ones(1), sdf, origin, inv_h, skin, mu_s, mu_k, h, act)
    return float(np.dot(x[0] - skin * n, -up)), float(np.dot(v[0], -up))


@pytest.mark.parametrize("deg", [20.0, 28.0])
def test_friction_sticks_on_a_slope_below_static_angle(deg):
    """Coulomb: a particle at rest on a slope with tan(theta) below the static coefficient stays
    put, at the cotton step (39 us), where a step's inward speed h g cos is smaller than the
    projection's tolerance (the old bound counted that depth as impulse too, and the position
    crept h a_t every step)."""
    s, vs = _on_slope(np.radians(deg), mu_k=0.5, mu_s=0.6)
    assert abs(s) < 1e-7 and abs(vs) < 1e-9


@pytest.mark.parametrize("deg", [35.0, 50.0])
def test_friction_slides_down_a_slope_with_coulomb_acceleration(deg):
    """Above the static angle the particle slides with a = g (sin - mu_k cos): the normal impulse
    is counted once (the old bound, depth / h plus the inward speed, doubled it and held the
    particle at 35 degrees)."""
    th, t = np.radians(deg), 0.2
    s, vs = _on_slope(th, mu_k=0.5, mu_s=0.6, t=t)
    a = 9.81 * (np.sin(th) - 0.5 * np.cos(th))
    assert s == pytest.approx(0.5 * a * t * t, rel=2e-3)
    assert vs == pytest.approx(a * t, rel=2e-3)


def test_parsed_meshes_are_kept_on_disk_by_content(cache_dir, sphere_path, tmp_path, monkeypatch):
    V0, F0 = B._parse_mesh(sphere_path)
    V1, F1 = B._parse_mesh_cached(sphere_path)  # parses (or finds what an earlier test kept)
    files = list(cache_dir.glob("mesh_*.npz"))
    assert len(files) >= 1 and not list(cache_dir.glob("*.tmp"))
    copy = tmp_path / "same.ply"  # the same bytes elsewhere: the same cache file, never parsed
    copy.write_bytes(sphere_path.read_bytes())
    monkeypatch.setattr(B, "_parse_mesh", lambda p: pytest.fail("parsed again"))
    V2, F2 = B._parse_mesh_cached(copy)
    for V, F in ((V1, F1), (V2, F2)):
        assert V.dtype == V0.dtype and F.dtype == F0.dtype
        assert np.array_equal(V, V0) and np.array_equal(F, F0)
    monkeypatch.undo()
    for f in cache_dir.glob("mesh_*.npz"):
        f.write_bytes(b"not an npz")  # corrupt: parsed again and rewritten
    V3, F3 = B._parse_mesh_cached(copy)
    assert np.array_equal(V3, V0) and np.array_equal(F3, F0)
    assert np.array_equal(B._parse_mesh_cached(copy)[0], V0)
