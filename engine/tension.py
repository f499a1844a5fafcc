"""Tension after assembly (docs/METHOD.md section 4): link strains, stresses and a strain colour map.

Definitions (all vectorised over the (H, W) atlas of engine.model, no loops over particles):

Link strain. For every link of the lattice, eps = (l - l0) / l0, signed (+ stretch, - compression),
with l the current length and l0 its rest length (b for structural links, b sqrt 2 for diagonals).
Link kinds follow the model's maps: weft = kx (node -> right neighbour, along a grid row), warp =
ky (node -> upper neighbour, along a column), shear = the two diagonals kd1 (up-right) and kd2
(up-left).

Shear strain of a cell. A complete cell carries both diagonals; for small strains their strains are
e_d1 = (e_weft + e_warp) / 2 + gamma / 2 and e_d2 = (e_weft + e_warp) / 2 - gamma / 2, so the
engineering shear strain (about the change of the 90 degree angle between warp and weft, in
radians) is gamma = e_d1 - e_d2. Its sign: positive when the up-right diagonal is the longer one.

Per particle. warp / weft strain = mean of the strains of the particle's links of that kind (up to
two each; 0 where it has none); shear = mean gamma of the complete cells the particle is a corner
of (0 where none). The scalar "tension strain", used for the colours, is the largest principal
value of the small-strain tensor [[e_weft, gamma/2], [gamma/2, e_warp]]:
    e_1 = (e_weft + e_warp) / 2 + sqrt(((e_weft - e_warp) / 2)^2 + (gamma / 2)^2)
It reduces to max(e_warp, e_weft) when there is no shear, and it also catches bias stretch
(a pull along a diagonal shows as shear plus equal warp/weft strain).

Stress (force per unit width, N/m), linear like the step kernels. Per link family: the force of
the link divided by the width of fabric it represents. A structural link has stiffness
k_link = K * share (engine.model._structural_weights: share = complete adjacent cells / 2, at
least 1/2) and represents a strip of width share * b, so its stress is
    sigma_link = k_link (l - l0) / (share * b) = K eps,
K = the piece's lattice constant (LatticeStiffness.kx for weft, .ky for warp, N/m); for a cell's
shear tau = K_d gamma (LatticeStiffness.kd, the lattice's in-plane shear modulus). Per particle
we also give the membrane stress resultants of the lattice's energy density
W = 1/2 k_x e_x^2 + 1/2 k_y e_y^2 + 1/2 k_d (e_x + e_y)^2 + 1/2 k_d gamma^2 (engine.material):
    sigma_weft = k_x e_x + k_d (e_x + e_y),  sigma_warp = k_y e_y + k_d (e_x + e_y),  tau = k_d gamma.
(The fabric's large-strain stiffening, Model.stiffening, is not applied here: strains are exact,
stresses are the small-strain linear law.)

Colour map ("strain map" convention of CLO / Marvelous Designer): stretch in percent on a rainbow
scale, interpolated linearly in sRGB between the stops
    0 % blue (0, 0, 255) -> 25 % of scale cyan (0, 255, 255) -> 50 % green (0, 255, 0)
      -> 75 % yellow (255, 255, 0) -> 100 % of scale and above red (255, 0, 0),
with the default scale 0..10 % (STRAIN_SCALE) and values above it clamped to red. Compression
continues the spectrum past blue into violet: 0 % blue -> -COMPRESSION_SCALE (default -5 %) and
below violet (128, 0, 255). Pass compression_scale=None to show compression as blue (0 %).
Colours are sRGB uint8 (what images, PLY, OBJ and viewers expect); glTF's COLOR_0 is linear, so
engine.export converts with srgb_to_linear before writing GLB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

STRAIN_SCALE = 0.10  # stretch shown as full red (fraction; 10 %)
COMPRESSION_SCALE = 0.05  # compression shown as full violet (fraction; 5 %)

# (fraction of the scale, sRGB) stops of the stretch side, and the compression end colour
STRETCH_STOPS = (
    (0.00, (0, 0, 255)),
    (0.25, (0, 255, 255)),
    (0.50, (0, 255, 0)),
    (0.75, (255, 255, 0)),
    (1.00, (255, 0, 0)),
)
COMPRESSION_COLOR = (128, 0, 255)
ZERO_COLOR = STRETCH_STOPS[0][1]


@dataclass
class LinkStrains:
    """Signed strain of every link, stored at the link's start node as in the model's maps.

    Arrays are (H, W); entries where the link does not exist are 0 and False in the masks.
    """

    weft: np.ndarray  # kx links (i, j) -> (i, j + 1)
    warp: np.ndarray  # ky links (i, j) -> (i + 1, j)
    d1: np.ndarray  # kd1 links (i, j) -> (i + 1, j + 1)
    d2: np.ndarray  # kd2 links (i, j) -> (i + 1, j - 1)
    weft_mask: np.ndarray
    warp_mask: np.ndarray
    d1_mask: np.ndarray
    d2_mask: np.ndarray
    cell_gamma: np.ndarray  # (H, W) engineering shear strain of cell (i, j) = eps_d1 - eps_d2
    cell_mask: np.ndarray  # (H, W) complete cell with its lower-left corner at (i, j)

    def structural(self) -> np.ndarray:
        """Flat strains of all structural (warp and weft) links."""
        return np.concatenate([self.weft[self.weft_mask], self.warp[self.warp_mask]])


@dataclass
class Tension:
    """Per particle (flat, H * W; 0 for dead nodes): strains (fractions) and stresses (N/m)."""

    warp: np.ndarray
    weft: np.ndarray
    shear: np.ndarray  # engineering shear strain gamma (about radians)
    tension: np.ndarray  # largest principal strain (the colour scalar)
    stress_warp: np.ndarray  # N/m, membrane stress resultants of the lattice law
    stress_weft: np.ndarray
    stress_shear: np.ndarray
    links: LinkStrains


def _link_strain(x3: np.ndarray, l0: np.ndarray, di: int, dj: int, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Strain of links (i, j) -> (i + di, j + dj) where k > 0; (H, W) strain and mask."""
    H, W = k.shape
    eps = np.zeros((H, W))
    mask = k > 0
    # destination slice for the start nodes that have a partner inside the atlas
    i0, i1 = 0, H - di
    j0, j1 = max(0, -dj), W - max(0, dj)
    a = x3[i0:i1, j0:j1]
    b = x3[i0 + di:i1 + di, j0 + dj:j1 + dj]
    lr = l0[i0:i1, j0:j1]
    m = mask[i0:i1, j0:j1]
    length = np.sqrt(((b - a) ** 2).sum(axis=-1))
    e = np.where(m, (length - lr) / np.where(lr > 0, lr, 1.0), 0.0)
    eps[i0:i1, j0:j1] = e
    full = np.zeros((H, W), dtype=bool)
    full[i0:i1, j0:j1] = m
    return eps, full


def link_strains(model, x: np.ndarray) -> LinkStrains:
    """Signed strain (l - l0) / l0 of every structural and diagonal link for positions x (H*W, 3)."""
    H, W = model.H, model.W
    x3 = np.asarray(x, dtype=np.float64).reshape(H, W, 3)
    b = model.rest
    ex, mx = _link_strain(x3, b, 0, 1, model.kx)
    ey, my = _link_strain(x3, b, 1, 0, model.ky)
    e1, m1 = _link_strain(x3, b * math.sqrt(2.0), 1, 1, model.kd1)
    e2, m2 = _link_strain(x3, b * math.sqrt(2.0), 1, -1, model.kd2)
    # cell (i, j): diagonal kd1[i, j] and kd2[i, j + 1] (which runs (i, j + 1) -> (i + 1, j))
    cm = np.zeros((H, W), dtype=bool)
    cm[:, :-1] = m1[:, :-1] & m2[:, 1:]
    g = np.zeros((H, W))
    g[:, :-1] = np.where(cm[:, :-1], e1[:, :-1] - e2[:, 1:], 0.0)
    return LinkStrains(weft=ex, warp=ey, d1=e1, d2=e2, weft_mask=mx, warp_mask=my, d1_mask=m1, d2_mask=m2,
                       cell_gamma=g, cell_mask=cm)


def _mean_at_ends(val: np.ndarray, mask: np.ndarray, di: int, dj: int) -> np.ndarray:
    """Per-node mean of link values over the links (start node and end node) touching the node."""
    H, W = val.shape
    s = np.where(mask, val, 0.0)
    c = mask.astype(np.float64)
    tot = s.copy()
    cnt = c.copy()
    # end node (i + di, j + dj) of the link at (i, j)
    i0, i1 = 0, H - di
    j0, j1 = max(0, -dj), W - max(0, dj)
    tot[i0 + di:i1 + di, j0 + dj:j1 + dj] += s[i0:i1, j0:j1]
    cnt[i0 + di:i1 + di, j0 + dj:j1 + dj] += c[i0:i1, j0:j1]
    return np.where(cnt > 0, tot / np.where(cnt > 0, cnt, 1.0), 0.0)


def _mean_over_cells(val: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per-node mean over the complete cells the node is a corner of (cell (i, j) has corners
    (i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1))."""
    H, W = val.shape
    s = np.where(mask, val, 0.0)
    c = mask.astype(np.float64)
    tot = np.zeros((H, W))
    cnt = np.zeros((H, W))
    for di in (0, 1):
        for dj in (0, 1):
            tot[di:, dj:] += s[:H - di, :W - dj]
            cnt[di:, dj:] += c[:H - di, :W - dj]
    return np.where(cnt > 0, tot / np.where(cnt > 0, cnt, 1.0), 0.0)


def lattice_maps(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K_weft, K_warp, K_d) (H, W) maps of each node's piece lattice constants, N/m (0 dead)."""
    pid = model.piece_id
    kx = np.array([p.lattice.kx for p in model.pieces] + [0.0])
    ky = np.array([p.lattice.ky for p in model.pieces] + [0.0])
    kd = np.array([p.lattice.kd for p in model.pieces] + [0.0])
    sel = np.where(pid >= 0, pid, len(model.pieces))
    return kx[sel], ky[sel], kd[sel]


def link_stress(model, ls: LinkStrains) -> dict[str, np.ndarray]:
    """Force per unit width (N/m) of every link family: K * eps (see module docstring)."""
    Kx, Ky, Kd = lattice_maps(model)
    return {"weft": np.where(ls.weft_mask, Kx * ls.weft, 0.0),
            "warp": np.where(ls.warp_mask, Ky * ls.warp, 0.0),
            "shear": np.where(ls.cell_mask, Kd * ls.cell_gamma, 0.0)}


def principal_strain(weft: np.ndarray, warp: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """Largest principal value of [[weft, gamma/2], [gamma/2, warp]]."""
    c = 0.5 * (weft + warp)
    r = np.sqrt((0.5 * (weft - warp)) ** 2 + (0.5 * gamma) ** 2)
    return c + r


def particle_tension(model, x: np.ndarray) -> Tension:
    """Per-particle warp / weft / shear strain, tension strain and stress for positions x (H*W, 3)."""
    ls = link_strains(model, x)
    warp = _mean_at_ends(ls.warp, ls.warp_mask, 1, 0)
    weft = _mean_at_ends(ls.weft, ls.weft_mask, 0, 1)
    shear = _mean_over_cells(ls.cell_gamma, ls.cell_mask)
    live = model.mass > 0
    warp, weft, shear = (np.where(live, a, 0.0) for a in (warp, weft, shear))
    ten = np.where(live, principal_strain(weft, warp, shear), 0.0)
    Kx, Ky, Kd = lattice_maps(model)
    s_weft = Kx * weft + Kd * (weft + warp)
    s_warp = Ky * warp + Kd * (weft + warp)
    s_shear = Kd * shear
    flat = lambda a: np.ascontiguousarray(a.reshape(-1))  # noqa: E731
    return Tension(warp=flat(warp), weft=flat(weft), shear=flat(shear), tension=flat(ten),
                   stress_warp=flat(s_warp), stress_weft=flat(s_weft), stress_shear=flat(s_shear), links=ls)


def embedded_values(model, per_particle: np.ndarray) -> np.ndarray:
    """Values at the embedded points (bonding + hem), interpolated with their embedding weights."""
    N = model.H * model.W
    pp = np.asarray(per_particle, dtype=np.float64)
    if pp.shape[:2] == (model.H, model.W) and pp.shape[0] != N:
        pp = pp.reshape((N,) + pp.shape[2:])
    tail = pp.shape[1:]
    v = pp.reshape(N, -1)
    idx, w = model.emb.idx, model.emb.w
    safe = np.where(idx >= 0, idx, 0)
    wt = np.where(idx >= 0, w, 0.0)
    out = (v[safe] * wt[..., None]).sum(axis=1)
    return out.reshape((len(idx),) + tail)


def strain_colors(strain: np.ndarray, scale: float = STRAIN_SCALE,
                  compression_scale: Optional[float] = COMPRESSION_SCALE) -> np.ndarray:
    """sRGB uint8 (n, 3) colours of strains (fractions, signed) on the strain-map scale.

    Stretch: 0 -> blue, scale (default 10 %) and above -> red, through cyan, green, yellow.
    Compression: 0 -> blue, -compression_scale (default 5 %) and below -> violet; None: blue.
    Non-finite strains are shown as mid grey.
    """
    if not scale > 0:
        raise ValueError(f"scale must be > 0, not {scale!r}")
    if compression_scale is not None and not compression_scale > 0:
        raise ValueError(f"compression_scale must be > 0 or None, not {compression_scale!r}")
    e = np.asarray(strain, dtype=np.float64).reshape(-1)
    finite = np.isfinite(e)
    e = np.where(finite, e, 0.0)
    f = np.clip(e / scale, 0.0, 1.0)
    xs = np.array([s for s, _ in STRETCH_STOPS])
    cs = np.array([c for _, c in STRETCH_STOPS], dtype=np.float64)
    rgb = np.stack([np.interp(f, xs, cs[:, c]) for c in range(3)], axis=-1)
    if compression_scale is not None:
        t = np.clip(-e / compression_scale, 0.0, 1.0)[:, None]
        comp = (1.0 - t) * np.asarray(ZERO_COLOR, float) + t * np.asarray(COMPRESSION_COLOR, float)
        rgb = np.where((e < 0)[:, None], comp, rgb)
    rgb = np.where(finite[:, None], rgb, 128.0)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def tension_colors(model, x: np.ndarray, xe: Optional[np.ndarray] = None, scale: float = STRAIN_SCALE,
                   compression_scale: Optional[float] = COMPRESSION_SCALE) -> tuple[np.ndarray, np.ndarray]:
    """(per-particle (H*W, 3), per-embedded-point (k, 3)) sRGB uint8 colours of the tension strain.

    Embedded points take the tension strain interpolated from their grid particles (xe unused;
    accepted so callers can pass the state as they have it).
    """
    t = particle_tension(model, x).tension
    te = embedded_values(model, t)
    return (strain_colors(t, scale, compression_scale), strain_colors(te, scale, compression_scale))


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB -> linear (IEC 61966-2-1). uint8 input is read as 0..255, floats as 0..1; returns
    float64 in 0..1 of the same shape (alpha channels, if any, must be split off by the caller)."""
    a = np.asarray(c)
    v = a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear (0..1 floats) -> sRGB (0..1 floats), the inverse of srgb_to_linear."""
    v = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1 / 2.4) - 0.055)


def srgb8_to_linear8(c: np.ndarray) -> np.ndarray:
    """uint8 sRGB (n, 3) or RGBA (n, 4) -> uint8 linear; alpha is copied unchanged."""
    a = np.asarray(c, dtype=np.uint8)
    out = a.copy()
    out[..., :3] = np.clip(np.rint(srgb_to_linear(a[..., :3]) * 255.0), 0, 255).astype(np.uint8)
    return out
