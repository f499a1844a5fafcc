"""The largest eigenvalue of M^-1 K, by Lanczos on the stiffness matrix of a state: the step bound.

Why not Gershgorin alone: the row sums of |K| count every link of a particle in every direction
(4k per link end), while a link only resists stretch along itself (k d d^T). On a square lattice
with warp, weft and diagonal links the stiffest mode (neighbours moving against each other along
the warp) has lambda = 4 kx + 2 kd1 + 2 kd2 (+ bending), about half the row sum, so the Gershgorin
step was ~1/sqrt(2) of the stable one. Lanczos on M^-1/2 K M^-1/2 finds the largest eigenvalue
itself (a few tens of products K u, each one numpy pass over the grid).

K is the linear part at a state x: each link k d d^T (d its direction at x; the tension term
(T/l)(I - d d^T) is left out: a few % at the strains a garment sees, inside the step's safety),
each bending stencil kb c c^T (isotropic, as in kernels._node_bending), each seam pair and chain
spring k c c^T through the embedding weights, taken isotropic (an upper bound of k d d^T), and
each seam hinge's stencil k c c^T (engine.seamhinge, SimOptions.seam_bending), as if every pair
were welded.
"""

from __future__ import annotations

import numpy as np

LINKS = ((0, 1, "kx"), (1, 0, "ky"), (1, 1, "kd1"), (1, -1, "kd2"))
LANCZOS_ITERS = 60  # Krylov dimension at most
LANCZOS_TOL = 1e-4  # relative change of the top Ritz value that ends the iteration
ROUND = 1e-3  # the result is rounded up to this relative step (deterministic whatever the BLAS)


def _sl(n: int, d: int) -> tuple[slice, slice]:
    """(source, target) slices along one axis for an offset d."""
    return (slice(0, n - d), slice(d, n)) if d >= 0 else (slice(-d, n), slice(0, n + d))


class Stiffness:
    """K u for the grid links, bending and seam springs at positions x (H*W, 3)."""

    def __init__(self, model, x: np.ndarray, seams):
        H, W = model.H, model.W
        self.H, self.W = H, W
        x3 = np.asarray(x, np.float64).reshape(H, W, 3)
        self.links = []
        for di, dj, name in LINKS:
            k = getattr(model, name)
            (ai, bi), (aj, bj) = _sl(H, di), _sl(W, dj)
            kk = k[ai, aj]
            d = x3[bi, bj] - x3[ai, aj]
            ln = np.linalg.norm(d, axis=-1, keepdims=True)
            d = np.where(ln > 1e-12, d / np.where(ln > 1e-12, ln, 1.0), 0.0)
            if (kk > 0).any():
                self.links.append(((ai, aj), (bi, bj), kk[..., None], d))
        self.bend = [(kb[1:-1, :] if di else kb[:, 1:-1], di) for kb, di in ((model.kbx, 0), (model.kby, 1))
                     if (kb > 0).any()]
        # seam springs as a sparse C (spring x particle: +w on side b's ties, -w on side a's):
        # their K is C^T diag(k) C per component, applied with bincount
        idx, w = model.emb.idx, model.emb.w
        rows, cols, vals, ks = [], [], [], []
        for a, b, k in ((seams.pair_a, seams.pair_b, seams.k_pair), (seams.chain_a, seams.chain_b, seams.k_chain)):
            base = sum(len(x) for x in ks)
            for e, sign in ((a, -1.0), (b, 1.0)):
                i, wt = idx[e], w[e]
                ok = i >= 0
                rows.append((base + np.arange(len(e)))[:, None].repeat(i.shape[1], axis=1)[ok])
                cols.append(i[ok])
                vals.append(sign * wt[ok])
            ks.append(np.asarray(k, np.float64))
        hinges = getattr(seams, "hinges", None)
        if hinges is not None and len(hinges[0]):  # the seam hinges' stencils (engine.seamhinge): C rows too
            from .seamhinge import stencil
            base = sum(len(x) for x in ks)
            r, c, v, k = stencil(hinges, idx, w, seams.pair_a, seams.pair_b)
            rows.append(base + r)
            cols.append(c)
            vals.append(v)
            ks.append(k)
        self.n_springs = sum(len(x) for x in ks)
        self.c_rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        self.c_cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
        self.c_vals = np.concatenate(vals) if vals else np.zeros(0)
        self.c_k = np.concatenate(ks) if ks else np.zeros(0)

    def apply(self, u: np.ndarray) -> np.ndarray:
        """K u, u (H*W, 3)."""
        H, W = self.H, self.W
        u3 = u.reshape(H, W, 3)
        out = np.zeros((H, W, 3))
        for a, b, kk, d in self.links:
            s = kk * np.sum(d * (u3[b] - u3[a]), axis=-1, keepdims=True) * d
            out[a] -= s
            out[b] += s
        for kb, di in self.bend:
            kb = kb[..., None]
            if di:
                L = kb * (u3[:-2] - 2.0 * u3[1:-1] + u3[2:])
                out[:-2] += L
                out[1:-1] -= 2.0 * L
                out[2:] += L
            else:
                L = kb * (u3[:, :-2] - 2.0 * u3[:, 1:-1] + u3[:, 2:])
                out[:, :-2] += L
                out[:, 1:-1] -= 2.0 * L
                out[:, 2:] += L
        flat = out.reshape(-1, 3)
        if self.n_springs:
            r, c, wv, k = self.c_rows, self.c_cols, self.c_vals, self.c_k
            for comp in range(3):
                stretch = k * np.bincount(r, wv * u[c, comp], self.n_springs)  # k (e_b - e_a)
                flat[:, comp] += np.bincount(c, wv * stretch[r], flat.shape[0])
        return flat


def max_eigenvalue(stiff: Stiffness, inv_mass: np.ndarray, iters: int = LANCZOS_ITERS,
                   tol: float = LANCZOS_TOL) -> float:
    """The largest eigenvalue of M^-1 K (= of M^-1/2 K M^-1/2), 1/s^2, by Lanczos with full
    reorthogonalisation from a fixed start; the top Ritz value plus its residual bound, rounded up
    to ROUND (so that the step does not depend on the last bits of a BLAS sum)."""
    s = np.sqrt(np.maximum(inv_mass, 0.0))[:, None]
    n = s.shape[0]
    q = np.random.default_rng(0).standard_normal((n, 3)) * (s > 0)
    if not q.any():
        return 0.0
    q /= np.linalg.norm(q)
    Q, alpha, beta = [q], [], []
    theta = 0.0
    for it in range(iters):
        z = s * stiff.apply(s * Q[-1])
        alpha.append(float(np.sum(z * Q[-1])))
        for qq in Q:  # full reorthogonalisation (iters is small)
            z -= np.sum(z * qq) * qq
        b = float(np.linalg.norm(z))
        T = np.diag(alpha) + np.diag(beta, 1) + np.diag(beta, -1)
        vals, vecs = np.linalg.eigh(T)
        new = float(vals[-1]) + b * abs(float(vecs[-1, -1]))  # Ritz value + residual bound
        if b < 1e-12 * max(new, 1e-300) or (it > 4 and abs(new - theta) <= tol * new):
            theta = new
            break
        theta = new
        beta.append(b)
        Q.append(z / b)
    if theta <= 0.0:
        return 0.0
    e = np.floor(np.log10(theta))
    unit = ROUND * 10.0 ** e
    return float(np.ceil(theta / unit) * unit)
