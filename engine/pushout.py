"""Pieces placed slightly inside the body: pushed out to the skin before sewing.

Why: pattern tools place panels by a rule of thumb around their own body (GarmentCode's circle
skirt's back panel starts 2.2 cm inside its mean body at the buttocks), and a body other than the
one a pattern was placed for is never quite the same shape. Contact resolves a particle by pushing
it to the NEAREST surface, so fabric that starts inside is torn across the body; a shallow start,
though, has an obvious fix that the user would make by hand.

What is done, per piece with particles inside (phi < 0), at most ``PUSH_OUT_MAX`` deep:
1. Move the whole piece rigidly along the mean outward normal of the body at its inside particles
   until every particle is ``skin + PUSH_OUT_CLEARANCE`` off the skin (a few Newton-like rounds:
   each moves by the largest shortfall along that direction). The fabric stays unstrained.
2. If that fails (a piece wrapped around a limb: moving it out on one side moves it in on the
   other), the rigid move is undone and each particle of the piece that is too near is projected
   to skin + clearance along the field's gradient (as contact would, but from outside, so the
   projection goes the right way); the fabric then starts slightly dented.
Deeper starts are refused (SimulationError naming the pieces and the depth): a piece placed through
the body is a placement error, not a rounding one. Each push is a warning naming the piece, its
depth and what was done.
"""

from __future__ import annotations

import numpy as np

PUSH_OUT_MAX = 0.03  # m: deeper starts are refused
PUSH_OUT_CLEARANCE = 0.002  # m beyond the collision skin
RIGID_ROUNDS = 6


def push_out_start(model, body, x: np.ndarray, free: np.ndarray, skin: float) -> tuple[list[str], str]:
    """Push pieces that start up to PUSH_OUT_MAX inside the body out to skin + clearance, in place
    on x (N, 3). Returns (one warning per piece moved, ""), or ([], why) for deeper starts (x
    untouched; the caller refuses the run with that message)."""
    idx = np.nonzero(free)[0]
    phi, _ = body.sample(x[idx])
    inside = phi < 0.0
    if not inside.any():
        return [], ""
    pid = model.piece_id.reshape(-1)
    depth = {int(p): float(-phi[inside & (pid[idx] == p)].min()) for p in np.unique(pid[idx[inside]])}
    deep = {p: d for p, d in depth.items() if d > PUSH_OUT_MAX}
    if deep:
        names = ", ".join(f"'{model.pieces[p].name}' ({int((pid[idx[inside]] == p).sum())} particles, "
                          f"{d * 100:.1f} cm deep)" for p, d in deep.items())
        return [], (f"pieces start inside the body ({body.name}): {names}; up to {PUSH_OUT_MAX * 100:g} cm is "
                    f"pushed out, deeper is a placement error: move them outside (the pieces' placement) or "
                    f"assemble with --body none")
    target = skin + PUSH_OUT_CLEARANCE
    out = []
    for p, d in depth.items():
        sel = idx[pid[idx] == p]
        how = _rigid_push(body, x, sel, target) or _project_push(body, x, sel, target)
        out.append(f"piece '{model.pieces[p].name}' started up to {d * 100:.1f} cm inside the body "
                   f"({body.name}): {how} to {target * 1000:.0f} mm off the skin before sewing")
    return out, ""


def _rigid_push(body, x: np.ndarray, sel: np.ndarray, target: float) -> str:
    """Translate the particles sel along the mean outward normal at those too near until all are
    at phi >= target; '' (and x unchanged) if that does not work within RIGID_ROUNDS."""
    x0 = x[sel].copy()
    phi, grad = body.sample(x0)
    near = phi < target
    n = grad[near].mean(axis=0)
    ln = float(np.linalg.norm(n))
    if ln < 0.3:  # normals that cancel: the piece is wrapped around something
        return ""
    n /= ln
    shift = 0.0
    for _ in range(RIGID_ROUNDS):
        phi, grad = body.sample(x0 + shift * n)
        low = phi < target
        if not low.any():
            x[sel] = x0 + shift * n
            return f"moved {shift * 100:.1f} cm as a whole"
        rate = np.maximum(grad[low] @ n, 0.3)  # phi grows about this fast along n
        shift += float(((target - phi[low]) / rate).max())
        if shift > 3.0 * (target + PUSH_OUT_MAX):
            break
    return ""


def project_out(body, x: np.ndarray, sel: np.ndarray, target: float) -> str:
    """Project each particle of sel nearer than `target` to the body along the field's gradient to
    phi = target, in place on x (engine.multilevel: a prolonged state's particles between coarse
    nodes on the skin lie a fraction of a mm inside it, and contact would push them out in one
    step, at metres per second)."""
    return _project_push(body, x, sel, target)


def _project_push(body, x: np.ndarray, sel: np.ndarray, target: float) -> str:
    """Project each too-near particle of sel along the field's gradient to phi = target."""
    p = x[sel].copy()
    moved = np.zeros(len(sel), bool)
    for _ in range(8):
        phi, grad = body.sample(p)
        low = phi < target - 1e-7
        if not low.any():
            break
        moved |= low
        p[low] += grad[low] * (target - phi[low])[:, None]
    x[sel] = p
    return f"{int(moved.sum())} particles projected out"
