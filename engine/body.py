"""The mannequin: a static triangle mesh plus a signed distance field (SDF) for cloth collision.

Why a field: exact point-to-mesh distance costs ~4 us/point even with libigl's AABB tree, while a
trilinear lookup in a regular grid costs ~20 ns and runs inside the numba step. The field is built
once per body, cached on disk by the mesh's content hash, and is static afterwards.

Conventions: metres (no unit conversion), sign NEGATIVE INSIDE the body, ``sdf[i, j, k]`` is the
distance at ``origin + (i, j, k) * spacing``.

How the field is built (``_build_sdf``):
1. A coarse lattice (every ``COARSE_RATIO``-th fine node: 4 x 5 mm = H = 2 cm) gets exact
   distances (``_SolidDistance``: libigl's unsigned distance to the skin faces, sign from the
   generalised winding number).
2. Each fine node gets a rigorous lower bound of |d| from the 8 corners of its coarse cell
   (distance is 1-Lipschitz: |d(p)| >= |d(c)| - |p - c|). Nodes whose bound is below ``BAND``
   (3 cm) get exact libigl distances (~260k points/s near the surface on 2 cores).
3. All other fine nodes have |d| >= BAND > H*sqrt(3)/2, so their nearest coarse node lies inside
   the empty ball around them and has their sign for certain. They keep the coarse trilinear
   value, raised to at least the lower bound (no far node claims to be nearer than it is).
   Every node of the cell around a point is exact while |d| < BAND - sqrt(3) h = 2.1 cm; between
   2.1 and 3 cm accuracy degrades towards the coarse lattice's (~1 mm), beyond it only the sign
   and |d| >= ~3 cm are guaranteed. Collision only ever looks at |d| of a few mm.

Spacing choice (default body; |trilinear(field) - exact igl| in mm at 38,000 uniform random
points with |d| < 2 cm, 22,000 of them outside; nodes = grid size; band = exact fine nodes):

    h      all: mean   p99    max   outside: mean  p99   max    nodes   band    build (2 cores)
    4 mm        0.043  0.36  1.61           0.040  0.30  1.60   17.8M   1.58M   ~5 s
    5 mm        0.066  0.50  2.89           0.060  0.42  1.75    9.3M   0.82M   ~3 s
    6 mm        0.090  0.66  2.68           0.082  0.54  2.02    5.7M   0.48M   ~2 s
    8 mm        0.151  1.07  4.42           0.136  0.85  3.23    2.4M   0.21M   ~1.3 s

The mean is small (smooth skin: error ~ h^2 / 8R); the max comes from creases where the distance
has a kink (armpits, crotch, between fingers and toes, inside thin fingers where the medial axis
is) and trilinear interpolation rounds the kink off by up to ~h/2. We use h = 5 mm: the default
body builds in ~3 s on 2 cores when the machine is quiet (up to ~2x more under load), loads from
the cache in ~0.05 s (37 MB .npz), and is off by 0.07 mm on average, < 3 mm worst case
(tests/test_body.py checks mean < 0.15 mm, p99 < 1 mm, max < 0.6 h). Big meshes get a coarser
spacing so that the grid stays below ``MAX_NODES`` nodes (memory and build time).

Collision (``collide_body``): Newton projection along the interpolant's gradient to phi = skin.
In gaps narrower than 2 * skin (between toes, fingers) phi = skin does not exist; particles end
on the gap's medial axis, still outside (phi > 0) but less than skin from the surface.
Throughput (default body, particles within 1 cm of the skin, ~60 % in contact, 2 cores): with
load average ~1, 6-9e6 particles/s parallel, 3-5e6/s on one thread, for 1e4 and 1e5 particles;
with the cores already busy the parallel kernel collapses (0.5-2e6/s) while
``collide_body_serial`` keeps ~3e6/s.

Sign: the generalised winding number w (libigl's fast winding number: inside where w > 1/2),
not the pseudonormal at the nearest point. Why: real body meshes intersect themselves (GarmentCode's
mean_all body: the arm's skin runs 24 triangles deep into the left shoulder). The pseudonormal of
such a buried sheet points into the torso, so an 11 x 5 x 4 cm region inside the shoulder read as
~3 cm outside and the field's slope bound was 49.6. The winding number counts the enclosing
surfaces and is right there. Distance: buried faces (whose outer side is still inside, w > 1/2)
are dropped before the distance is taken, so |phi| is the distance to the solid's real skin.

Checks (``check_field``, stored with the cached field): the slope bound (``Body.lipschitz``) and
the field's sign against libigl's exact winding number on a fixed sample of points (uniform in
the mesh's box and near its skin, counted where |phi| > 0.6 h, the interpolation error). A slope
bound above ``LIPSCHITZ_WARN`` or any disagreement is a warning (``Body.warnings``, in the
metrics); more than ``SIGN_ERROR_FRACTION`` of the sample on the wrong side is an error.

Meshes that are not watertight are repaired when they can be (vertices merged, holes filled with
trimesh) with a warning, and refused otherwise: inside and outside are not defined across holes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit, prange

DEFAULT_BODY = Path(__file__).parent / "assets" / "bodies" / "makehuman_hm08_body_cc0.obj"

SPACING = 0.005  # m, fine grid step h (see the table in the module docstring)
COARSE_RATIO = 4  # coarse lattice = every 4th fine node (2 cm)
BAND = 0.03  # m, |d| below which fine nodes hold exact distances
MARGIN = 0.05  # m, grid extends this far (plus a few cells) beyond the mesh bounding box
MARGIN_CELLS = 3
NEAR_LIMIT = 0.02  # m: the collision kernel's clearance cache trusts the field's slope below this
MAX_EXTENT = 5.0  # m, larger bounding boxes are rejected (probably millimetres or centimetres)
MAX_NODES = 24_000_000  # spacing grows beyond this (about 100 MB of float32)
LIPSCHITZ_WARN = 3.0  # slope bound above this: the field has jumps (sqrt(3) for an exact field)
SIGN_ERROR_FRACTION = 0.01  # more than this share of the check sample on the wrong side: refused
CHECK_POINTS = 3000  # sample size of the sign check (half uniform, half near the skin)
CACHE_VERSION = 2  # 2: winding-number sign, buried faces dropped, field check stored; bump when the build changes so stale cache files are not reused


@dataclass(eq=False)
class Body:
    """A static collision body: its mesh and its signed distance field (metres, negative inside)."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32
    content_hash: str  # sha256 of vertex (float64 LE) + face (int32 LE) bytes
    sdf: np.ndarray  # (nx, ny, nz) float32
    origin: np.ndarray  # (3,) float64, position of sdf[0, 0, 0]
    spacing: float  # m, grid step h
    name: str
    watertight: bool = True
    from_cache: bool = False
    build_seconds: float = 0.0
    grid_params: dict = field(default_factory=dict)  # what the cache key was built from
    check: dict = field(default_factory=dict)  # check_field: sign_checked, sign_disagreements
    repaired: str = ""  # what was done to make the mesh watertight ("" when nothing)
    _lipschitz: float | None = field(default=None, repr=False)

    @property
    def inv_h(self) -> float:
        """1 / spacing, the form the kernels take."""
        return 1.0 / self.spacing

    @property
    def grid_max(self) -> np.ndarray:
        """Position of the last grid node sdf[-1, -1, -1]."""
        return self.origin + (np.array(self.sdf.shape) - 1) * self.spacing

    @property
    def lipschitz(self) -> float:
        """A bound on |grad phi| of the sampled (trilinear) field wherever 0 <= phi < NEAR_LIMIT.

        Per axis: the largest node difference / spacing over the cells that hold points with
        0 <= phi < NEAR_LIMIT (a cell's extremes are at its corners), combined as a Euclidean norm: sqrt(3)
        for an exact distance field. Only the exact band counts (the far field's bounded coarse
        values jump more). Lets the collision kernel skip particles that cannot have reached the
        skin: from a point with phi = d, reaching phi = skin takes a move of at least
        (min(d, NEAR_LIMIT) - skin) / lipschitz."""
        if self._lipschitz is None:
            self._lipschitz = field_lipschitz(self.sdf, self.spacing)
        return self._lipschitz

    @property
    def warnings(self) -> list[str]:
        """Why this body's field may be wrong (empty when it passed ``check_field``)."""
        out = [f"body mesh {self.name} was not watertight and was repaired ({self.repaired})"] if self.repaired else []
        if self.lipschitz > LIPSCHITZ_WARN:
            out.append(f"body {self.name}: the distance field's slope bound is {self.lipschitz:.2f} "
                       f"(> {LIPSCHITZ_WARN:g}; an exact field has 1.73): it jumps somewhere near the skin")
        bad = int(self.check.get("sign_disagreements", 0))
        if bad:
            out.append(f"body {self.name}: the distance field's sign disagrees with the winding number at "
                       f"{bad} of {int(self.check.get('sign_checked', 0))} check points")
        return out

    def field_report(self) -> dict:
        """The field check as numbers, for the metrics."""
        return {"lipschitz": self.lipschitz, "sign_checked": int(self.check.get("sign_checked", 0)),
                "sign_disagreements": int(self.check.get("sign_disagreements", 0)),
                "buried_faces": int(self.check.get("buried_faces", 0)), "repaired": self.repaired}

    def sample(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Field value and unit gradient at (N, 3) points, for tests and tools (not the step)."""
        p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        phi = np.empty(len(p))
        grad = np.empty((len(p), 3))
        _sample_many(self.sdf, self.origin, self.inv_h, p, phi, grad)
        return phi, grad


def field_lipschitz(sdf: np.ndarray, spacing: float) -> float:
    """Body.lipschitz of a field: computed once at the build and kept in its cache file's check."""
    la = _field_slopes(sdf, NEAR_LIMIT) / spacing
    return float(np.sqrt(np.sum(np.maximum(la, 1.0) ** 2))) * (1.0 + 1e-6)


# --------------------------------------------------------------------------------------------
# Loading


def load_body(spec: "str | os.PathLike[str] | None", *, spacing: float | None = None,
              use_cache: bool = True) -> Body | None:
    """Load a collision body: "default" (bundled mannequin), "none"/None (no body) or a mesh path.

    Any trimesh-loadable mesh (OBJ/STL/PLY/GLB/...) in metres. Raises ValueError naming the file
    for missing, unreadable, empty, non-finite or absurdly large (> 5 m) meshes and for open
    meshes that cannot be repaired; warns when it repaired one or when the field looks suspicious.
    """
    if spec is None:
        return None
    if isinstance(spec, str) and spec.strip().lower() in ("none", ""):
        return None
    if isinstance(spec, str) and spec.strip().lower() == "default":
        path, name = DEFAULT_BODY, "default"
    else:
        path = Path(spec).expanduser()
        name = path.stem
    vertices, faces = read_mesh(path)
    return body_from_arrays(vertices, faces, name=name, spacing=spacing, use_cache=use_cache,
                            source=str(path))


_MESH_MEMO: dict[tuple[str, int, int], tuple[np.ndarray, np.ndarray]] = {}
MESH_MEMO_SIZE = 8  # bodies a long-lived process (the service) keeps parsed


def read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate a triangle mesh file; every failure is a ValueError naming the file.

    A file read before in this process (same path, size and modification time) is not parsed again:
    parsing the mannequin's OBJ was 0.15 of a job's 0.4 s of preparation in the service."""
    if not path.is_file():
        raise ValueError(f"body mesh file not found: {path}")
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    hit = _MESH_MEMO.get(key)
    if hit is None:
        hit = _parse_mesh_cached(path)
        if len(_MESH_MEMO) >= MESH_MEMO_SIZE:
            _MESH_MEMO.pop(next(iter(_MESH_MEMO)))
        _MESH_MEMO[key] = hit
    return hit[0].copy(), hit[1].copy()


MESH_CACHE_VERSION = 1  # bump when _parse_mesh changes what it makes of a file


def _parse_mesh_cached(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """_parse_mesh, its arrays kept on disk (cache_dir(), mesh_<key>.npz) by the file's content
    hash and trimesh's version: a new process (a CLI run, a corpus worker) reading a body seen
    before neither imports trimesh (1-3 s) nor parses the file (0.15 s for the mannequin)."""
    data = path.read_bytes()
    try:
        from importlib.metadata import version
        reader = version("trimesh")
    except Exception:  # no metadata: key on the file alone
        reader = "?"
    key = hashlib.sha256(data + f"|mesh {MESH_CACHE_VERSION}|trimesh {reader}".encode()).hexdigest()[:32]
    cached = cache_dir() / f"mesh_{key}.npz"
    if cached.is_file():
        try:
            with open(cached, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                V, F = np.ascontiguousarray(z["vertices"]), np.ascontiguousarray(z["faces"])
            if V.dtype == np.float64 and F.dtype == np.int64 and V.ndim == 2 and F.ndim == 2 and len(F):
                return V, F
        except Exception:  # corrupt or foreign: parse again (and rewrite it)
            pass
    V, F = _parse_mesh(path)
    _store_npz(cached, vertices=V, faces=F)
    return V, F


def _store_npz(path: Path, **arrays: np.ndarray) -> OSError | None:
    """Write arrays to path atomically (a tmp file beside it, then os.replace); returns the error
    instead of raising it (a cache that cannot be written is only slower: the callers decide)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; the cache may be shared between users
        os.replace(tmp, path)
        tmp = None
        return None
    except OSError as exc:
        return exc
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _parse_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """trimesh's reading of the file, vertices merged by position when that closes an open mesh."""
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable input
        raise ValueError(f"cannot read body mesh {path}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise ValueError(f"body mesh {path} contains no triangles")
    if not mesh.is_watertight:
        # OBJ/STL split vertices at UV seams or per face; merging by position often closes them.
        merged = mesh.copy()
        merged.merge_vertices(merge_tex=True, merge_norm=True)
        merged.update_faces(merged.nondegenerate_faces())
        merged.remove_unreferenced_vertices()
        if len(merged.faces) > 0:
            mesh = merged
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def is_watertight(faces: np.ndarray) -> bool:
    """Every undirected edge shared by exactly two faces, each direction used once (oriented)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    n = int(e.max()) + 1
    directed = np.sort(e[:, 0] * n + e[:, 1])
    if np.any(directed[1:] == directed[:-1]):
        return False
    und = np.sort(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    _, counts = np.unique(und, return_counts=True)
    return bool(np.all(counts == 2))


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    """Enclosed volume (divergence theorem); negative for an inside-out closed mesh."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def body_from_arrays(vertices: np.ndarray, faces: np.ndarray, *, name: str = "mesh",
                     spacing: float | None = None, use_cache: bool = True,
                     source: str | None = None) -> Body:
    """Validate a mesh given as arrays, repair or refuse it if it is open, and build (or load from
    cache) its SDF; the field is checked (``check_field``) and refused when badly broken."""
    import time

    label = source or name
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise ValueError(f"body mesh {label} contains no triangles")
    if not np.all(np.isfinite(V)):
        raise ValueError(f"body mesh {label} has non-finite vertex coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"body mesh {label} has face indices out of range")
    extent = V.max(0) - V.min(0)
    if float(extent.max()) > MAX_EXTENT:
        raise ValueError(f"body mesh {label} is {extent.max():.3g} m across (> {MAX_EXTENT} m): "
                         "it must be in metres")
    if float(extent.max()) <= 0.0:
        raise ValueError(f"body mesh {label} is degenerate (zero size)")
    repaired = ""
    if not is_watertight(F):
        V, F, repaired = repair_mesh(V, F, label)
    vol = _signed_volume(V, F)
    if abs(vol) <= 1e-6 * float(extent.max()) ** 3:
        raise ValueError(f"body mesh {label} encloses no volume ({abs(vol) * 1e6:.3g} cm^3): a body must be a "
                         "closed surface, not a sheet")
    if vol < 0.0:
        # inside-out (inward normals): the sign of every distance would be flipped
        warnings.warn(f"body mesh {label} is inside out (negative volume): flipping its faces",
                      UserWarning, stacklevel=4)
        F = np.ascontiguousarray(F[:, [0, 2, 1]])
    F32 = F.astype(np.int32)
    content_hash = hashlib.sha256(V.astype("<f8").tobytes() + F32.astype("<i4").tobytes()).hexdigest()

    if spacing is not None and not (math.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"SDF spacing must be a positive number of metres, got {spacing!r}")
    h = float(spacing) if spacing else SPACING
    origin, shape, h = _grid_layout(V, h)
    params = dict(version=CACHE_VERSION, h=h, ratio=COARSE_RATIO, band=BAND, shape=shape,
                  origin=origin.tolist(), sign="winding number", check=CHECK_POINTS)
    key = hashlib.sha256((content_hash + repr(sorted(params.items()))).encode()).hexdigest()[:32]

    t0 = time.perf_counter()
    cached = _cache_load(key, shape) if use_cache else None
    from_cache = cached is not None
    if cached is None:
        dist = _SolidDistance(V, F)
        sdf = _build_sdf(dist, origin, h, shape)
        check = check_field(sdf, origin, h, V, F)
        check["buried_faces"] = int(dist.buried.sum())
        check["lipschitz"] = field_lipschitz(sdf, h)
        if use_cache:
            _cache_store(key, sdf, check)
    else:
        sdf, check = cached
    body = Body(vertices=V, faces=F32, content_hash=content_hash, sdf=sdf, origin=origin,
                spacing=h, name=name, watertight=True, from_cache=from_cache,
                build_seconds=time.perf_counter() - t0, grid_params=params, check=check, repaired=repaired,
                _lipschitz=check.get("lipschitz"))
    _refuse_broken_field(body, label)
    for w in body.warnings:
        warnings.warn(w, UserWarning, stacklevel=4)
    return body


def _refuse_broken_field(body: Body, label: str) -> None:
    """A field with more than SIGN_ERROR_FRACTION of its check sample on the wrong side is unusable."""
    n, bad = int(body.check.get("sign_checked", 0)), int(body.check.get("sign_disagreements", 0))
    if n and bad > SIGN_ERROR_FRACTION * n:
        raise ValueError(f"body mesh {label}: its distance field puts {bad} of {n} check points on the wrong "
                         f"side of the skin (winding number); the mesh is probably broken (overlapping shells, "
                         f"flipped parts)")


def repair_mesh(V: np.ndarray, F: np.ndarray, label: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Make an open mesh watertight or refuse it (ValueError naming the file).

    Why refuse: inside and outside are defined only for a closed surface; a winding-number sign
    across a large gap is a guess. Repairs tried: merging vertices that share a position (OBJ/STL
    split them at UV seams), dropping degenerate and duplicate faces, then closing each boundary
    loop with a fan around its centroid (a cut-off neck, wrist or ankle of a scan)."""
    import trimesh

    mesh = trimesh.Trimesh(V, F, process=False)
    done = []
    nv = len(mesh.vertices)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) < nv:
        done.append(f"{nv - len(mesh.vertices)} duplicate vertices merged")
    trimesh.repair.fix_winding(mesh)
    V2, F2 = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if not is_watertight(F2):
        loops = _boundary_loops(F2)
        if loops is None:
            raise ValueError(f"body mesh {label} is not watertight and cannot be repaired: its open edges do "
                             f"not form simple loops (non-manifold); close it in a mesh editor")
        V2, F2 = _fill_loops(V2, F2, loops)
        done.append(f"{len(loops)} hole{'s' if len(loops) != 1 else ''} filled "
                    f"({sum(len(lp) for lp in loops)} boundary edges)")
    if len(F2) == 0 or not is_watertight(F2):
        raise ValueError(f"body mesh {label} is not watertight and cannot be repaired (every edge must be "
                         f"shared by exactly two triangles); close it in a mesh editor")
    return V2, F2, ", ".join(done) or "faces re-oriented"


def _boundary_loops(F: np.ndarray) -> list[np.ndarray] | None:
    """The open boundary as loops of vertex ids in the faces' edge direction, or None when a
    vertex has more than one outgoing boundary edge (or an edge is used twice in one direction)."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    n = int(F.max()) + 1
    code = e[:, 0] * n + e[:, 1]
    if len(np.unique(code)) < len(code):
        return None
    rev = e[:, 1] * n + e[:, 0]
    open_e = e[~np.isin(rev, code)]
    if len(open_e) == 0:
        return []
    if len(np.unique(open_e[:, 0])) < len(open_e):
        return None
    nxt = dict(zip(open_e[:, 0].tolist(), open_e[:, 1].tolist()))
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt.get(v)
            if v is None:
                return None
        if v != start:
            return None
        loops.append(np.array(loop, np.int64))
    return loops


def _fill_loops(V: np.ndarray, F: np.ndarray, loops: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Close each boundary loop with a fan around a new vertex at its centroid, oriented so that
    every boundary edge (a -> b) gets its reverse (b -> a)."""
    newV, newF = [V], [F]
    nv = len(V)
    for loop in loops:
        c = nv
        nv += 1
        newV.append(V[loop].mean(0, keepdims=True))
        a, b = loop, np.roll(loop, -1)
        newF.append(np.stack([b, a, np.full(len(loop), c)], axis=1))
    return np.concatenate(newV), np.concatenate(newF)


# --------------------------------------------------------------------------------------------
# Building the field


def _grid_layout(V: np.ndarray, h: float) -> tuple[np.ndarray, tuple[int, int, int], float]:
    """Origin, shape and spacing of a grid covering the bbox + margin, ending on coarse nodes."""
    lo, hi = V.min(0), V.max(0)
    r = COARSE_RATIO
    while True:
        margin = MARGIN + MARGIN_CELLS * h
        cells = np.ceil((hi - lo + 2 * margin) / (h * r)).astype(np.int64) * r
        shape = tuple(int(c) + 1 for c in cells)
        if shape[0] * shape[1] * shape[2] <= MAX_NODES:
            break
        h *= 1.25
    # centre the grid on the mesh so the margin is equal on both sides
    origin = (lo + hi) / 2 - cells * h / 2
    return origin.astype(np.float64), shape, h  # type: ignore[return-value]


class _SolidDistance:
    """Exact signed distance to the solid a closed mesh bounds, negative inside (see the module
    docstring): unsigned distance to the skin faces, sign from the generalised winding number."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.buried = buried_faces(self.V, self.F)
        self.F_skin = np.ascontiguousarray(self.F[~self.buried])

    def __call__(self, P: np.ndarray) -> np.ndarray:
        import igl

        if len(P) == 0:
            return np.zeros(0)
        P = np.ascontiguousarray(P, dtype=np.float64)
        # |pseudonormal distance|, not the UNSIGNED type: the same magnitude, but bit-identical to the
        # fields built before the sign came from the winding number (results of bodies without
        # buried faces do not move)
        d = igl.signed_distance(P, self.V, self.F_skin, igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
        w = igl.fast_winding_number(self.V, self.F, P)
        return np.where(w > 0.5, -np.abs(d), np.abs(d))


def buried_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(F,) bool: faces whose outer side is inside the solid (winding number > 1/2 just outside
    the face centre), i.e. skin of a self-intersecting mesh that runs inside another part."""
    import igl

    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 0.0
    edge = float(np.median(np.linalg.norm(b - a, axis=1)))
    probe = (a + b + c) / 3.0 + (1e-2 * edge) * n / np.where(ok, ln, 1.0)[:, None]
    w = igl.fast_winding_number(V, F, np.ascontiguousarray(probe))
    return ok & (w > 0.5)


def _build_sdf(dist: _SolidDistance, origin: np.ndarray, h: float,
               shape: tuple[int, int, int]) -> np.ndarray:
    """Coarse exact lattice + exact narrow band + bounded coarse values elsewhere (see docstring)."""
    r = COARSE_RATIO
    nx, ny, nz = shape
    cshape = ((nx - 1) // r + 1, (ny - 1) // r + 1, (nz - 1) // r + 1)
    H = h * r
    ci = [origin[a] + H * np.arange(cshape[a]) for a in range(3)]
    CP = np.stack(np.meshgrid(*ci, indexing="ij"), axis=-1).reshape(-1, 3)
    coarse = dist(CP).reshape(cshape)

    sdf = np.empty(shape, dtype=np.float32)
    need = np.zeros(shape, dtype=np.bool_)
    _fill_from_coarse(coarse, r, h, BAND, sdf, need)
    idx = np.flatnonzero(need)
    if len(idx):
        ii, jj, kk = np.unravel_index(idx, shape)
        P = origin + h * np.stack([ii, jj, kk], axis=1).astype(np.float64)
        sdf.reshape(-1)[idx] = dist(P).astype(np.float32)
    return sdf


def check_points(V: np.ndarray, F: np.ndarray, n: int = CHECK_POINTS) -> np.ndarray:
    """A fixed (seeded) sample for the field check: half uniform in the mesh's box plus 2 cm, half
    on the skin moved up to 2 cm along the face normal (both sides)."""
    rng = np.random.default_rng(12345)
    lo, hi = V.min(0) - 0.02, V.max(0) + 0.02
    uni = rng.uniform(lo, hi, size=(n - n // 2, 3))
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1)
    fi = rng.choice(len(F), size=n // 2, p=area / area.sum())
    u, v = rng.uniform(size=(2, n // 2, 1))
    flip = (u + v) > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    on = a[fi] + u * (b[fi] - a[fi]) + v * (c[fi] - a[fi])
    nrm = cr[fi] / np.maximum(area[fi], 1e-300)[:, None]
    near = on + nrm * rng.uniform(-0.02, 0.02, size=(n // 2, 1))
    return np.concatenate([uni, near])


def check_field(sdf: np.ndarray, origin: np.ndarray, h: float, V: np.ndarray, F: np.ndarray) -> dict:
    """The field's sign against libigl's exact winding number on ``check_points``, counted where
    the field is farther than 0.6 h (its interpolation error) from the skin."""
    import igl

    P = check_points(V, F)
    phi = np.empty(len(P))
    grad = np.empty((len(P), 3))
    _sample_many(sdf, origin, 1.0 / h, P, phi, grad)
    sure = np.abs(phi) > 0.6 * h
    w = igl.winding_number(V, np.ascontiguousarray(F, dtype=np.int64), np.ascontiguousarray(P[sure]))
    bad = (w > 0.5) != (phi[sure] < 0.0)
    return {"sign_checked": int(sure.sum()), "sign_disagreements": int(bad.sum())}


@njit(cache=True, nogil=True, parallel=True)
def _fill_from_coarse(coarse, r, h, band, sdf, need):  # pragma: no cover - numba
    """Coarse trilinear value + Lipschitz lower bound of |d| per fine node; flag band nodes.

    Nodes with bound < band are flagged for exact evaluation; the others get the coarse value,
    with its magnitude raised to the bound (the true |d| is at least that).
    """
    nx, ny, nz = sdf.shape
    cx, cy, cz = coarse.shape
    inv_r = 1.0 / r
    for i in prange(nx):
        i0 = min(i // r, cx - 2)
        fx = (i - i0 * r) * inv_r
        for j in range(ny):
            j0 = min(j // r, cy - 2)
            fy = (j - j0 * r) * inv_r
            for k in range(nz):
                k0 = min(k // r, cz - 2)
                fz = (k - k0 * r) * inv_r
                val = 0.0
                lb = 0.0
                for a in range(2):
                    wx = fx if a == 1 else 1.0 - fx
                    dx = (a - fx) * r * h
                    for b in range(2):
                        wy = fy if b == 1 else 1.0 - fy
                        dy = (b - fy) * r * h
                        for c in range(2):
                            wz = fz if c == 1 else 1.0 - fz
                            dz = (c - fz) * r * h
                            d = coarse[i0 + a, j0 + b, k0 + c]
                            val += wx * wy * wz * d
                            lbv = abs(d) - math.sqrt(dx * dx + dy * dy + dz * dz)
                            if lbv > lb:
                                lb = lbv
                on_node = (i % r == 0) and (j % r == 0) and (k % r == 0)
                if on_node:  # coincides with a coarse node: already exact
                    sdf[i, j, k] = coarse[i // r, j // r, k // r]
                    need[i, j, k] = False
                elif lb < band:
                    sdf[i, j, k] = val
                    need[i, j, k] = True
                else:
                    # |d| >= band > H*sqrt(3)/2 here, so the nearest coarse node lies inside the
                    # empty ball around this node and has the right sign for certain.
                    d_near = coarse[i0 + int(fx + 0.5), j0 + int(fy + 0.5), k0 + int(fz + 0.5)]
                    if (val >= 0.0) == (d_near >= 0.0):
                        a_val = max(abs(val), lb)
                    else:
                        a_val = lb
                    sdf[i, j, k] = a_val if d_near >= 0.0 else -a_val
                    need[i, j, k] = False


# --------------------------------------------------------------------------------------------
# Disk cache


def cache_dir() -> Path:
    """SEAMSIM_CACHE_DIR, or ~/.cache/seamsim/sdf."""
    env = os.environ.get("SEAMSIM_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "seamsim" / "sdf"


def _cache_path(key: str) -> Path:
    return cache_dir() / f"sdf_{key}.npz"


def _cache_load(key: str, shape: tuple[int, int, int]) -> tuple[np.ndarray, dict] | None:
    """The cached field and its check, or None if absent, unreadable, corrupt (zip CRC) or mismatched."""
    path = _cache_path(key)
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            if str(z["key"]) != key:
                raise ValueError("key mismatch")
            sdf = np.ascontiguousarray(z["sdf"])  # reading the member checks its CRC32
            check = json.loads(str(z["check"]))
        if sdf.shape != tuple(shape) or sdf.dtype != np.float32 or not np.all(np.isfinite(sdf)):
            raise ValueError("bad array")
        return sdf, check
    except Exception as exc:  # corrupt or foreign file: rebuild, never crash
        warnings.warn(f"ignoring corrupt SDF cache file {path} ({exc}); rebuilding", UserWarning,
                      stacklevel=4)
        try:
            path.unlink()
        except OSError:
            pass
        return None


def _cache_store(key: str, sdf: np.ndarray, check: dict) -> None:
    """Write atomically (_store_npz); failures only warn."""
    path = _cache_path(key)
    exc = _store_npz(path, sdf=sdf, key=np.array(key), check=np.array(json.dumps(check)))
    if exc is not None:
        warnings.warn(f"cannot write SDF cache {path}: {exc}", UserWarning, stacklevel=4)


# --------------------------------------------------------------------------------------------
# numba kernels (fastmath off: results are bit-reproducible run to run)


@njit(cache=True, nogil=True)
def _field_slopes(sdf, near_limit):  # pragma: no cover - numba
    """Per axis, the largest |node difference| over the cells holding points with
    0 <= phi < near_limit (min corner < near_limit, max corner >= 0): see Body.lipschitz."""
    nx, ny, nz = sdf.shape
    out = np.zeros(3)
    for i in range(nx - 1):
        for j in range(ny - 1):
            for k in range(nz - 1):
                lo = np.inf
                hi = -np.inf
                for a in range(2):
                    for b in range(2):
                        for c in range(2):
                            val = sdf[i + a, j + b, k + c]
                            lo = min(lo, val)
                            hi = max(hi, val)
                if lo >= near_limit or hi < 0.0:
                    continue
                for a in range(2):
                    for b in range(2):
                        out[0] = max(out[0], abs(sdf[i + 1, j + a, k + b] - sdf[i, j + a, k + b]))
                        out[1] = max(out[1], abs(sdf[i + a, j + 1, k + b] - sdf[i + a, j, k + b]))
                        out[2] = max(out[2], abs(sdf[i + a, j + b, k + 1] - sdf[i + a, j + b, k]))
    return out


@njit(cache=True, nogil=True, inline="always")
def _clamp(u, hi):  # pragma: no cover - numba
    """Clamp a grid coordinate to [0, hi]; NaN maps to 0 so a NaN position never reads outside
    the array (int(NaN) is undefined)."""
    u = u if u > 0.0 else 0.0
    return u if u < hi else hi


@njit(cache=True, nogil=True, inline="always")
def _sdf_sample_raw(sdf, origin, inv_h, px, py, pz):  # pragma: no cover - numba
    """Trilinear value and the exact (unnormalised) gradient of the trilinear interpolant.

    Outside the grid: value at the clamped point + distance to the grid box, and a unit gradient
    pointing away from the box.
    """
    nx, ny, nz = sdf.shape
    ux = (px - origin[0]) * inv_h
    uy = (py - origin[1]) * inv_h
    uz = (pz - origin[2]) * inv_h
    cx = _clamp(ux, nx - 1.0)
    cy = _clamp(uy, ny - 1.0)
    cz = _clamp(uz, nz - 1.0)
    i = min(int(cx), nx - 2)
    j = min(int(cy), ny - 2)
    k = min(int(cz), nz - 2)
    fx = cx - i
    fy = cy - j
    fz = cz - k
    c000 = np.float64(sdf[i, j, k])
    c100 = np.float64(sdf[i + 1, j, k])
    c010 = np.float64(sdf[i, j + 1, k])
    c110 = np.float64(sdf[i + 1, j + 1, k])
    c001 = np.float64(sdf[i, j, k + 1])
    c101 = np.float64(sdf[i + 1, j, k + 1])
    c011 = np.float64(sdf[i, j + 1, k + 1])
    c111 = np.float64(sdf[i + 1, j + 1, k + 1])
    # interpolate along x, then y, then z (keeping the partials)
    c00 = c000 + (c100 - c000) * fx
    c10 = c010 + (c110 - c010) * fx
    c01 = c001 + (c101 - c001) * fx
    c11 = c011 + (c111 - c011) * fx
    c0 = c00 + (c10 - c00) * fy
    c1 = c01 + (c11 - c01) * fy
    phi = c0 + (c1 - c0) * fz
    # d/dx
    d00 = c100 - c000
    d10 = c110 - c010
    d01 = c101 - c001
    d11 = c111 - c011
    d0 = d00 + (d10 - d00) * fy
    d1 = d01 + (d11 - d01) * fy
    gx = (d0 + (d1 - d0) * fz) * inv_h
    # d/dy
    gy = ((c10 - c00) + ((c11 - c01) - (c10 - c00)) * fz) * inv_h
    # d/dz
    gz = (c1 - c0) * inv_h
    if ux == cx and uy == cy and uz == cz:  # inside the grid: out would be 0 (three divisions and a root
        return phi, gx, gy, gz  # less: a contact's 3-4 samples were bound by the divider)
    ox = (ux - cx) / inv_h
    oy = (uy - cy) / inv_h
    oz = (uz - cz) / inv_h
    out = math.sqrt(ox * ox + oy * oy + oz * oz)
    if out > 0.0:
        return phi + out, ox / out, oy / out, oz / out
    return phi, gx, gy, gz


@njit(cache=True, nogil=True)
def sdf_value(sdf: np.ndarray, origin: np.ndarray, inv_h: float, px: float, py: float,
              pz: float) -> float:  # pragma: no cover - numba
    """Field value only (``sdf_sample(...)[0]`` to rounding, ~2x cheaper): for quick rejects."""
    nx, ny, nz = sdf.shape
    ux = (px - origin[0]) * inv_h
    uy = (py - origin[1]) * inv_h
    uz = (pz - origin[2]) * inv_h
    cx = _clamp(ux, nx - 1.0)
    cy = _clamp(uy, ny - 1.0)
    cz = _clamp(uz, nz - 1.0)
    i = min(int(cx), nx - 2)
    j = min(int(cy), ny - 2)
    k = min(int(cz), nz - 2)
    fx = cx - i
    fy = cy - j
    fz = cz - k
    c000 = np.float64(sdf[i, j, k])
    c010 = np.float64(sdf[i, j + 1, k])
    c001 = np.float64(sdf[i, j, k + 1])
    c011 = np.float64(sdf[i, j + 1, k + 1])
    c00 = c000 + (np.float64(sdf[i + 1, j, k]) - c000) * fx
    c10 = c010 + (np.float64(sdf[i + 1, j + 1, k]) - c010) * fx
    c01 = c001 + (np.float64(sdf[i + 1, j, k + 1]) - c001) * fx
    c11 = c011 + (np.float64(sdf[i + 1, j + 1, k + 1]) - c011) * fx
    c0 = c00 + (c10 - c00) * fy
    c1 = c01 + (c11 - c01) * fy
    phi = c0 + (c1 - c0) * fz
    ox = ux - cx
    oy = uy - cy
    oz = uz - cz
    out2 = ox * ox + oy * oy + oz * oz
    if out2 > 0.0:
        phi += math.sqrt(out2) / inv_h
    return phi


@njit(cache=True, nogil=True)
def sdf_sample(sdf: np.ndarray, origin: np.ndarray, inv_h: float, px: float, py: float,
               pz: float) -> tuple[float, float, float, float]:  # pragma: no cover - numba
    """Trilinear field value and unit gradient at (px, py, pz) -> (phi, gx, gy, gz).

    The gradient is that of the trilinear interpolant (consistent with phi), normalised. Outside
    the grid: the value at the clamped point plus the distance to the grid box, gradient pointing
    away from the box. Where the gradient vanishes (a medial axis), (0, 1, 0) is returned.
    """
    phi, gx, gy, gz = _sdf_sample_raw(sdf, origin, inv_h, px, py, pz)
    n = math.sqrt(gx * gx + gy * gy + gz * gz)
    if n > 1e-12:
        return phi, gx / n, gy / n, gz / n
    return phi, 0.0, 1.0, 0.0


@njit(cache=True, nogil=True)
def _sample_many(sdf, origin, inv_h, p, phi, grad):  # pragma: no cover - numba
    for n in range(p.shape[0]):
        f, gx, gy, gz = sdf_sample(sdf, origin, inv_h, p[n, 0], p[n, 1], p[n, 2])
        phi[n] = f
        grad[n, 0] = gx
        grad[n, 1] = gy
        grad[n, 2] = gz


PROJECTION_ITERS = 8  # Newton steps at most; nearly all contacts need 1-2
PROJECTION_TOL = 1e-7  # m, accepted shortfall below the skin


@njit(cache=True, nogil=True)
def _to_skin(sdf, origin, inv_h, skin, px, py, pz):  # pragma: no cover - numba
    """(px, py, pz), below the skin, projected to phi = skin (within PROJECTION_TOL) and the field's
    gradient there.
    Newton steps along the interpolant's gradient: near creases its length is well below 1 and
    unit-length steps would converge only linearly."""
    phi, gx, gy, gz = _sdf_sample_raw(sdf, origin, inv_h, px, py, pz)
    return _to_skin_from(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz)


@njit(cache=True, nogil=True, inline="always")
def _to_skin_from(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz):  # pragma: no cover - numba
    """_to_skin from the sample (phi, gx, gy, gz) = _sdf_sample_raw at (px, py, pz) the caller has
    taken already (the contact kernel's test sample: one field lookup less per contact)."""
    px, py, pz, _, gx, gy, gz = _newton(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz, PROJECTION_ITERS)
    return px, py, pz, gx, gy, gz


@njit(cache=True, nogil=True, inline="always")
def _newton(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz, iters):  # pragma: no cover - numba
    """At most `iters` of _to_skin_from's Newton steps from the sample (phi, gx, gy, gz) at (px, py, pz):
    (px, py, pz, phi, gx, gy, gz) at the last sample. Stopped early where phi >= skin - PROJECTION_TOL,
    so _newton(..., 1) and then, if still below, _newton(..., PROJECTION_ITERS - 1) from its result is
    _newton(..., PROJECTION_ITERS) step for step."""
    for _ in range(iters):
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        if gn < 1e-12:  # exactly flat (medial axis): any direction, up is a safe guess
            gx, gy, gz, gn = 0.0, 1.0, 0.0, 1.0
        # step length (skin - phi) / |g|, at most 1/0.3 of the shortfall on flat spots
        step = (skin - phi) / (gn * max(gn, 0.3))
        px += gx * step
        py += gy * step
        pz += gz * step
        phi, gx, gy, gz = _sdf_sample_raw(sdf, origin, inv_h, px, py, pz)
        if phi >= skin - PROJECTION_TOL:
            break
    return px, py, pz, phi, gx, gy, gz


@njit(cache=True, nogil=True)
def collide_particle(x: np.ndarray, v: np.ndarray, i: int, sdf: np.ndarray, origin: np.ndarray,
                     inv_h: float, skin: float, mu_static: float, mu_kinetic: float,
                     inv_dt: float) -> bool:  # pragma: no cover - numba
    """One particle of ``collide_body`` (for fused njit kernels): True if it is in contact."""
    phi, gx, gy, gz = _sdf_sample_raw(sdf, origin, inv_h, x[i, 0], x[i, 1], x[i, 2])
    if phi >= skin:
        return False
    _respond_from(x, v, i, sdf, origin, inv_h, skin, mu_static, mu_kinetic, inv_dt, phi, gx, gy, gz)
    return True


@njit(cache=True, nogil=True, inline="always")
def _respond_from(x, v, i, sdf, origin, inv_h, skin, mu_static, mu_kinetic, inv_dt, phi, gx, gy,
                  gz):  # pragma: no cover - numba
    """The contact response of particle i, from the caller's sample _sdf_sample_raw(x[i]) =
    (phi < skin, gx, gy, gz): a contact costs ~3 lookups (test, Newton step, a stuck particle's
    check), ~20-25 ns of arithmetic each (a flat uint64-indexed lookup: 22.6 against 23.7 ns), so
    the test's is not made again. collide_body_serial does the same arithmetic in stages."""
    px = x[i, 0]
    py = x[i, 1]
    pz = x[i, 2]
    x0x, x0y, x0z = px, py, pz
    px, py, pz, gx, gy, gz = _to_skin_from(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz)
    x[i, 0] = px
    x[i, 1] = py
    x[i, 2] = pz
    stuck, tx, ty, tz = _contact_velocity(v, i, px - x0x, py - x0y, pz - x0z, gx, gy, gz, mu_static, mu_kinetic,
                                          inv_dt)
    if stuck:
        x[i, 0], x[i, 1], x[i, 2] = _stuck_back(sdf, origin, inv_h, skin, px, py, pz, tx, ty, tz, inv_dt)


@njit(cache=True, nogil=True, inline="always")
def _contact_velocity(v, i, dx, dy, dz, gx, gy, gz, mu_static, mu_kinetic, inv_dt):  # pragma: no cover - numba
    """v[i] after the contact whose projection moved the particle by (dx, dy, dz) onto the skin, where
    the field's gradient is (gx, gy, gz). Returns (stuck, tx, ty, tz): stuck when static friction
    holds and the step's tangential displacement (t / inv_dt) is to be undone (_stuck_back)."""
    # contact normal at the projected point (the last sample)
    gn = math.sqrt(gx * gx + gy * gy + gz * gz)
    if gn < 1e-12:
        gx, gy, gz, gn = 0.0, 1.0, 0.0, 1.0
    nx_ = gx / gn
    ny_ = gy / gn
    nz_ = gz / gn
    vx = v[i, 0]
    vy = v[i, 1]
    vz = v[i, 2]
    vn0 = vx * nx_ + vy * ny_ + vz * nz_
    # The normal impulse of the step (per unit mass): the inward velocity the contact cancels,
    # measured against the normal at the projected point (so a particle sliding over a curved skin
    # gets its centripetal impulse too). Not also depth / dt: for a particle resting on the skin the
    # depth is the same impulse again (h^2 a_n = h * h a_n), plus the projection's accepted
    # shortfall (up to PROJECTION_TOL, ~7x h a_n at the cotton step of 39 us), which made the
    # Coulomb bound 2-8x too large and different every step.
    dvn = max(-vn0, 0.0)
    # The velocity the step really had: v + (projection) / dt (position-based). On a smooth surface
    # the projection is along n and this only cancels the inward normal velocity; in a crease (the
    # back of an armpit) it also cancels the tangential velocity that carried the particle into the
    # other wall. Keeping that tangential velocity (as a plain normal cancel does) let a particle
    # pressed into a crease gain speed every step while it stayed put (24 -> 61 m/s), until the
    # stability guard aborted the run.
    vx += dx * inv_dt
    vy += dy * inv_dt
    vz += dz * inv_dt
    vn = vx * nx_ + vy * ny_ + vz * nz_
    # the contact stops inward motion and adds no speed: the normal part is at most the outward
    # speed it came with, the tangential part at most the tangential speed it came with (a deep
    # start projected sideways in a crease must not become a kick)
    vn_new = min(max(vn, 0.0), max(vn0, 0.0))
    tx = vx - vn * nx_
    ty = vy - vn * ny_
    tz = vz - vn * nz_
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    t0x = v[i, 0] - vn0 * nx_
    t0y = v[i, 1] - vn0 * ny_
    t0z = v[i, 2] - vn0 * nz_
    vt0 = math.sqrt(t0x * t0x + t0y * t0y + t0z * t0z)
    if vt > vt0:
        c = vt0 / vt
        tx *= c
        ty *= c
        tz *= c
        vt = vt0
    if vt <= mu_static * dvn:
        scale = 0.0  # static friction: stick
    else:
        scale = max(0.0, 1.0 - mu_kinetic * dvn / vt)  # kinetic: Coulomb-bounded slow-down
    v[i, 0] = vn_new * nx_ + tx * scale
    v[i, 1] = vn_new * ny_ + ty * scale
    v[i, 2] = vn_new * nz_ + tz * scale
    return scale == 0.0 and inv_dt > 0.0 and vt > 0.0, tx, ty, tz


@njit(cache=True, nogil=True, inline="always")
def _stuck_back(sdf, origin, inv_h, skin, px, py, pz, tx, ty, tz, inv_dt):  # pragma: no cover - numba
    """Static friction holds through the step: a stuck particle also gives back the step's tangential
    displacement dt * vt (cutting the velocity alone let it creep h * a_t every step, whatever the
    friction; a sliding one keeps its displacement, an O(h) lag of the Coulomb slow-down). On a
    concave skin that lands below it again: projected once more."""
    px -= tx / inv_dt
    py -= ty / inv_dt
    pz -= tz / inv_dt
    phi, gx, gy, gz = _sdf_sample_raw(sdf, origin, inv_h, px, py, pz)
    if phi < skin - PROJECTION_TOL:  # a concave skin: below again
        px, py, pz, _, _, _ = _to_skin_from(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz)
    return px, py, pz


@njit(cache=True, nogil=True, parallel=True)
def collide_body(x: np.ndarray, v: np.ndarray, inv_mass: np.ndarray, sdf: np.ndarray,
                 origin: np.ndarray, inv_h: float, skin: float, mu_static: float,
                 mu_kinetic: float, dt: float,
                 active_out: np.ndarray) -> int:  # pragma: no cover - numba
    """Push particles out to phi = skin, cancel inward velocity, apply Coulomb friction.

    x, v: (N, 3) float64, modified in place for particles with inv_mass > 0. The velocity becomes
    the one the step really had, v + (projection) / dt (see collide_particle: in a crease this
    also removes the tangential velocity that ran into the other wall); its normal part is
    clamped to [0, max(0, v.n)] (the contact stops inward motion and adds no outward speed). The
    normal impulse dvn = max(0, -v.n) (n at the projected point) bounds the tangential change:
    |vt| <= mu_static * dvn sticks (vt = 0, and the step's tangential displacement dt * vt is
    undone: a stuck particle stays put), otherwise vt *= max(0, 1 - mu_kinetic * dvn / |vt|).
    active_out[i] = 1 for particles in contact.
    Returns the number of contacts. Particles are independent: parallel yet deterministic.
    """
    n_contacts = 0
    inv_dt = 1.0 / dt if dt > 0.0 else 0.0
    for i in prange(x.shape[0]):
        hit = False
        if inv_mass[i] > 0.0:
            hit = collide_particle(x, v, i, sdf, origin, inv_h, skin, mu_static, mu_kinetic,
                                   inv_dt)
        active_out[i] = 1 if hit else 0
        if hit:
            n_contacts += 1
    return n_contacts


CONTACT_BLOCK = 512  # particles whose contacts collide_body_serial gathers before it responds to them


@njit(cache=True, nogil=True)
def collide_body_serial(x: np.ndarray, v: np.ndarray, inv_mass: np.ndarray, sdf: np.ndarray,
                        origin: np.ndarray, inv_h: float, skin: float, mu_static: float,
                        mu_kinetic: float, dt: float, active_out: np.ndarray,
                        x_ref: np.ndarray, clear: np.ndarray,
                        lipschitz: float, near_limit: float) -> int:  # pragma: no cover - numba
    """``collide_body`` on one thread, bit-identical results, with a clearance cache.

    Why the cache: sampling the 37 MB field costs ~100-150 ns a particle (cache misses), most of
    a step's time, while most particles are far from the body most of the time. A particle whose
    last sample (at x_ref[i]) found phi - skin = d >= 0 cannot reach the skin before it has moved
    (min(d, near_limit) - skin) / L, L = ``Body.lipschitz`` (the sampled field's own bound on
    |grad phi| below near_limit = NEAR_LIMIT, about sqrt(3)).
    Until then it is skipped after one distance check against x_ref (any motion counts: the
    leapfrog step, self-contact, a back-off restore). The skip never changes a result: contacts
    are exactly those of the uncached kernel. clear[i] < 0 forces a sample (initialise to -1).
    For small particle counts or a machine whose cores are already busy (parallel regions then
    wait on descheduled threads) this serial kernel beats the parallel one.

    Why in stages: a contact is one long chain of dependent arithmetic (test sample, Newton step,
    friction, a stuck particle's check: ~170 ns on the T-shirt, ~500 cycles, of which the field's
    cache misses are a fraction), too long for the core to overlap one particle's with the next.
    Per block of CONTACT_BLOCK particles: the tests (_test_block), then every contact's Newton
    projection (_project_block), then every response (_respond_block): each stage's iterations are
    independent, so the core runs several contacts at once. The same operations on the same
    numbers as collide_body's particle by particle: bit-identical (particles are independent)."""
    return collide_body_planes(x, v, inv_mass, sdf, origin, inv_h, skin, mu_static, mu_kinetic, dt, active_out,
                               x_ref, clear, lipschitz, near_limit, np.zeros((0, 4)), 0.0)


@njit(cache=True, nogil=True)
def collide_body_planes(x, v, inv_mass, sdf, origin, inv_h, skin, mu_static, mu_kinetic, dt, active_out, x_ref,
                        clear, lipschitz, near_limit, plane, plane_r):  # pragma: no cover - numba
    """collide_body_serial with the contact plane cache (SimOptions.contact_plane, opt-in; plane_r 0:
    off, and the results are collide_body_serial's bit for bit). Why: on a resting garment most
    contacts are the same particles step after step (the trousers while sewing: ~1,400 of 9,634
    particles, 92 % of the field samples), each paying two field samples for a displacement of
    micrometres. A contact's projected point p0 (kept in x_ref, unused for a contact) and the unit
    normal n0 there with the skin it was projected to (plane[i] = n0, s0) stand for the field
    while the particle stays within plane_r of p0: phi(x) ~ s0 + n0.(x - p0), wrong by about
    plane_r^2 / 2R on a skin of curvature radius R (0.5 mm on a 3 cm limb: 4 um). A plane contact
    (clear[i] = -1, plane[i, 3] >= 0) is then projected onto the plane and responds as a sampled
    one (_plane_contact); one leaving the disc is sampled again. Measured (session 15, 0.5 mm, README
    "Contact planes"): a step 5-9 % cheaper, but the equilibrium's step count moves -4 to +20 % (the
    five garments' CPU -8.6 % trousers to +6 % T-shirt) and GarmentCode's s002 no longer settles in
    its 60 s CPU (the default passes): opt-in."""
    return collide_body_live(x, v, inv_mass, sdf, origin, inv_h, skin, mu_static, mu_kinetic, dt, active_out, x_ref,
                             clear, lipschitz, near_limit, plane, plane_r, np.arange(x.shape[0]))


@njit(cache=True, nogil=True)
def collide_body_live(x, v, inv_mass, sdf, origin, inv_h, skin, mu_static, mu_kinetic, dt, active_out, x_ref,
                      clear, lipschitz, near_limit, plane, plane_r, live):  # pragma: no cover - numba
    """collide_body_planes over the particles live (int64, ascending; every particle that can have
    inv_mass > 0: Integrator's body group takes the model's fabric nodes). Why: the atlas's dead
    nodes (zero mass, never moved) cost a read and a write each; GarmentCode's s022 has 18,057
    fabric nodes of 152,832 (its tier bands), so the full walk spent most of its pass on nothing.
    Particles are independent, so the results are collide_body_planes' bit for bit (a node not in
    live keeps its active_out, 0 from the start)."""
    n_contacts = 0
    inv_dt = 1.0 / dt if dt > 0.0 else 0.0
    idx = np.empty(CONTACT_BLOCK, np.int64)
    s = np.empty((CONTACT_BLOCK, 7))
    n = live.shape[0]
    r2 = plane_r * plane_r
    for start in range(0, n, CONTACT_BLOCK):
        m, k = _test_block(x, v, inv_mass, sdf, origin, inv_h, skin, mu_static, mu_kinetic, inv_dt, active_out,
                           x_ref, clear, lipschitz, near_limit, live[start:min(start + CONTACT_BLOCK, n)], idx, s,
                           plane, r2)
        _project_block(x, sdf, origin, inv_h, skin, idx, s, m)
        _respond_block(x, v, sdf, origin, inv_h, skin, mu_static, mu_kinetic, inv_dt, idx, s, m)
        if r2 > 0.0:
            _keep_planes(x_ref, plane, skin, mu_kinetic, idx, s, m)
        n_contacts += m + k
    return n_contacts


@njit(cache=True, nogil=True)
def _test_block(x, v, inv_mass, sdf, origin, inv_h, skin, mu_static, mu_kinetic, inv_dt, active_out, x_ref, clear,
                lipschitz, near_limit, block, idx, s, plane, r2):  # pragma: no cover - numba
    """collide_body_serial's first stage for the particles block (indices): the clearance check, then, for
    those it does not clear, the field's full sample (value and gradient: a contact's projection
    starts from it), then the verdict. Three loops, so that the samples run back to back (one after
    the clearance check's branches cost ~50 ns, in a loop of their own ~29: the T-shirt). The value
    is sdf_value's inside the grid, bit for bit (outside, where the two round differently, it is the
    field box's 5 cm margin or more away: no contact, clear at near_limit either way). A contact's
    index goes to idx and its sample to s[:, 0:4]. With r2 > 0, a particle within its contact plane's
    disc is answered by the plane here (collide_body_planes). Returns (sampled contacts, plane contacts)."""
    m = 0
    k = 0
    for i in block:
        active_out[i] = 0
        if inv_mass[i] <= 0.0:
            continue
        c = clear[i]
        if c > 0.0:
            dx = x[i, 0] - x_ref[i, 0]
            dy = x[i, 1] - x_ref[i, 1]
            dz = x[i, 2] - x_ref[i, 2]
            if dx * dx + dy * dy + dz * dz < c * c:
                continue
        elif c < 0.0 and r2 > 0.0 and plane[i, 3] >= 0.0:  # a contact last step, with its plane
            dx = x[i, 0] - x_ref[i, 0]
            dy = x[i, 1] - x_ref[i, 1]
            dz = x[i, 2] - x_ref[i, 2]
            if dx * dx + dy * dy + dz * dz < r2:
                if _plane_contact(x, v, i, x_ref, plane, skin, mu_static, mu_kinetic, inv_dt, dx, dy, dz):
                    active_out[i] = 1
                    k += 1
                continue
        idx[m] = i
        m += 1
    for q in range(m):
        i = idx[q]
        s[q, 0], s[q, 1], s[q, 2], s[q, 3] = _sdf_sample_raw(sdf, origin, inv_h, x[i, 0], x[i, 1], x[i, 2])
    j = 0
    for q in range(m):
        i = idx[q]
        phi = s[q, 0]
        if phi >= skin:
            x_ref[i, 0] = x[i, 0]
            x_ref[i, 1] = x[i, 1]
            x_ref[i, 2] = x[i, 2]
            clear[i] = (min(phi, near_limit) - skin) / lipschitz
            continue
        clear[i] = -1.0
        active_out[i] = 1
        idx[j] = i
        for c in range(4):
            s[j, c] = s[q, c]
        j += 1
    return j, k


@njit(cache=True, nogil=True, inline="always")
def _plane_contact(x, v, i, x_ref, plane, skin, mu_static, mu_kinetic, inv_dt, dx, dy, dz):  # pragma: no cover - numba
    """Particle i, (dx, dy, dz) from its plane's point x_ref[i]: below the plane's skin, projected onto it
    and answered as _respond_from answers a sampled contact (the plane's normal for the field's
    gradient). True if in contact."""
    nx, ny, nz = plane[i, 0], plane[i, 1], plane[i, 2]
    phi = plane[i, 3] + nx * dx + ny * dy + nz * dz
    if phi >= skin:
        return False
    dep = skin - phi
    px = x[i, 0] + nx * dep
    py = x[i, 1] + ny * dep
    pz = x[i, 2] + nz * dep
    stuck, tx, ty, tz = _contact_velocity(v, i, nx * dep, ny * dep, nz * dep, nx, ny, nz, mu_static, mu_kinetic,
                                          inv_dt)
    if not stuck and mu_kinetic > 0.0:
        plane[i, 3] = -1.0  # sliding under friction: sampled again next step (_keep_planes)
    if stuck:
        px -= tx / inv_dt
        py -= ty / inv_dt
        pz -= tz / inv_dt
        ph = plane[i, 3] + nx * (px - x_ref[i, 0]) + ny * (py - x_ref[i, 1]) + nz * (pz - x_ref[i, 2])
        if ph < skin - PROJECTION_TOL:
            px += nx * (skin - ph)
            py += ny * (skin - ph)
            pz += nz * (skin - ph)
    x[i, 0] = px
    x[i, 1] = py
    x[i, 2] = pz
    return True


@njit(cache=True, nogil=True)
def _keep_planes(x_ref, plane, skin, mu_kinetic, idx, s, m):  # pragma: no cover - numba
    """Each sampled contact's plane for the next steps (collide_body_planes): its projected point
    s[:, 4:7] into x_ref, the unit gradient there and the skin into plane. Only a stuck contact's, or
    any without friction (sewing): a particle sliding under friction on a fixed plane leaves the
    curved skin along a straight line, without the skin's centripetal push (with every contact's
    plane kept, GarmentCode's s002 crept and never settled; with this rule too: the cause is open)."""
    for q in range(m):
        i = idx[q]
        if mu_kinetic > 0.0 and s[q, 0] == 0.0:
            plane[i, 3] = -1.0
            continue
        gx, gy, gz = s[q, 1], s[q, 2], s[q, 3]
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        if gn < 1e-12:
            gx, gy, gz, gn = 0.0, 1.0, 0.0, 1.0
        x_ref[i, 0] = s[q, 4]
        x_ref[i, 1] = s[q, 5]
        x_ref[i, 2] = s[q, 6]
        plane[i, 0] = gx / gn
        plane[i, 1] = gy / gn
        plane[i, 2] = gz / gn
        plane[i, 3] = skin


@njit(cache=True, nogil=True)
def _project_block(x, sdf, origin, inv_h, skin, idx, s, m):  # pragma: no cover - numba
    """The second stage: each contact's _to_skin_from, its first Newton step for all of them (nearly
    every contact needs one only), the rest for those still below. s[:, 1:4] becomes the gradient at
    the projected point, s[:, 4:7] the point; x is not written yet (the response needs the start)."""
    for q in range(m):
        i = idx[q]
        px, py, pz, phi, gx, gy, gz = _newton(sdf, origin, inv_h, skin, x[i, 0], x[i, 1], x[i, 2], s[q, 0],
                                              s[q, 1], s[q, 2], s[q, 3], 1)
        if phi < skin - PROJECTION_TOL:
            px, py, pz, phi, gx, gy, gz = _newton(sdf, origin, inv_h, skin, px, py, pz, phi, gx, gy, gz,
                                                  PROJECTION_ITERS - 1)
        s[q, 1] = gx
        s[q, 2] = gy
        s[q, 3] = gz
        s[q, 4] = px
        s[q, 5] = py
        s[q, 6] = pz


@njit(cache=True, nogil=True)
def _respond_block(x, v, sdf, origin, inv_h, skin, mu_static, mu_kinetic, inv_dt, idx, s,
                   m):  # pragma: no cover - numba
    """The last stage: each contact's velocity (_contact_velocity) and position (the projected point,
    or a stuck particle's _stuck_back), as _respond_from."""
    for q in range(m):
        i = idx[q]
        px, py, pz = s[q, 4], s[q, 5], s[q, 6]
        stuck, tx, ty, tz = _contact_velocity(v, i, px - x[i, 0], py - x[i, 1], pz - x[i, 2], s[q, 1], s[q, 2],
                                              s[q, 3], mu_static, mu_kinetic, inv_dt)
        if stuck:
            px, py, pz = _stuck_back(sdf, origin, inv_h, skin, px, py, pz, tx, ty, tz, inv_dt)
        x[i, 0] = px
        x[i, 1] = py
        x[i, 2] = pz
        s[q, 0] = 1.0 if stuck else 0.0  # for _keep_planes (the sample's value is spent)


@njit(cache=True, nogil=True, parallel=True)
def penetration(x: np.ndarray, sdf: np.ndarray, origin: np.ndarray, inv_h: float,
                tol: float) -> tuple[float, int]:  # pragma: no cover - numba
    """(max depth below phi = 0 in metres, number of particles with phi < -tol)."""
    n = x.shape[0]
    depths = np.zeros(n)
    count = 0
    for i in prange(n):
        phi = sdf_value(sdf, origin, inv_h, x[i, 0], x[i, 1], x[i, 2])
        if phi < 0.0:
            depths[i] = -phi
        if phi < -tol:
            count += 1
    max_depth = 0.0
    for i in range(n):
        if depths[i] > max_depth:
            max_depth = depths[i]
    return max_depth, count
