"""The body-contact skin that thins in the drape (`skin_drape`, 1 mm by default; None: off).

Why: the cloth rests `skin` off the body (a collision margin, not its thickness), so every line that
wraps the body is longer by about 2 pi skin per turn: at 4 mm, 2.5 cm or 3 % of an 84 cm waist
(GarmentCode's s026 back waist +3.08 % = 0 body + 3.24 offset - 0.16 rest). A thin skin from the
start removes that but changes the sewing too: GarmentCode's s026 (a pencil skirt whose waist has
no ease) then reads 1.70 % (0.68 offset, the rest its waist ending on a wider girth). Here the run
sews on `skin`; after `skin_ramp_after` of drape (default 0: as the drape starts), or once the
drape's drift first passes the equilibrium test if that comes first, the skin goes linearly to
`skin_drape` over `ramp_time`, and the equilibrium's calm time is counted only over drift windows
stepped on the final skin: the run still ends on the real equilibrium test, at the skin it
reports (the metrics' offset part uses it). Measured (README, Integration): s026 0.86 %, s023
0.91 %. The default since session 11 (2026-12-18): it costs drape steps where the garment settles
twice (GarmentCode's s029 +23 %, the dress +16 %) and GarmentCode's s002 ran into the 60 s CPU cap,
but it turns s026 and s023 into passes, keeps every passing design passing and lowers the bundled
dress's and trousers' seam length errors (0.79 -> 0.19 %, 0.69 -> 0.28 %); starting the ramp only
at the first calm window (skin_ramp_after past the drape time cap) costs more (s023 +56 % steps).

Thinning is safe for body contact's clearance cache (engine.body.collide_body_serial): a clearance
computed against the thicker skin, (phi - skin) / L, is smaller than against the thinner one.
"""

from __future__ import annotations

from typing import Optional


def skin_at(t: float, skin: float, final: float, t0: Optional[float], ramp_time: float) -> float:
    """The skin at simulated time t: `skin` before the ramp starts (t0 None or t < t0), then
    linear to `final` over ramp_time (at once when ramp_time is 0), `final` from t0 + ramp_time."""
    if t0 is None or t < t0:
        return skin
    if ramp_time <= 0.0 or t >= t0 + ramp_time:
        return final
    return skin + (final - skin) * (t - t0) / ramp_time


class SkinRamp:
    """The schedule of one run (module docstring): started once, at the drape's first calm window."""

    def __init__(self, skin: float, final: Optional[float], ramp_time: float):
        self.skin, self.ramp_time = float(skin), float(ramp_time)
        self.final = self.skin if final is None else min(self.skin, float(final))  # it only thins
        self.t0: Optional[float] = None  # simulated time the ramp started (None: not yet)

    @property
    def active(self) -> bool:
        """Whether the skin changes at all in this run."""
        return self.final != self.skin

    def start(self, t: float) -> None:
        """The drift first passed the test at t: the skin starts to thin (a second call keeps the first t)."""
        if self.active and self.t0 is None:
            self.t0 = float(t)

    def at(self, t: float) -> float:
        return skin_at(t, self.skin, self.final, self.t0, self.ramp_time)

    def settled_skin(self, t: float) -> bool:
        """Whether the skin is at its final value from t on: a drift window that starts at such a t
        was stepped on the final skin throughout (the equilibrium's calm counts only those)."""
        return not self.active or (self.t0 is not None and t >= self.t0 + self.ramp_time)
