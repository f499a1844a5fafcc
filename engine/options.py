"""Every option of an assembly, declared once: type, default, bounds, unit and a one-line help.

Groups (dataclasses; a field's metadata holds the rest): Assembly (what is built: body, fabric,
grid, join, seed), Integration (the time step), Staging (sew then drape), Seams, Contact,
Equilibrium (when the drape has settled), Run (checks, caps, threads). SimOptions is all the
simulation groups in one flat dataclass (opt.sew_damping, ...), AssembleOptions the Assembly group
plus a SimOptions. Both check their values against the bounds when made (ValueError naming the
option). From the same declarations:
    add_cli_flags(parser)      argparse flags, one argument group per option group, --help with
                               unit, bounds and default; options_from_args(args) reads them back
    rest_model(name)           a pydantic model of every option (the REST schema: its bounds give
                               the 422 messages); options_from_flat(values) makes AssembleOptions
    describe(caps)             one plain dict per option (the service's GET /api/options serves them;
                               the page builds its "More options" form from them)
    parse_setting("KEY=VALUE") one option from text (the developer tools' --set), typed and checked
Adding an option is one field here (and the code that reads it).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from .pattern import DEFAULT_MAX_PARTICLES, MAX_CELL_M, MIN_CELL_M

G = 9.81  # m/s^2


def opt(default: Any, help: str, unit: str = "", lo: Optional[float] = None, hi: Optional[float] = None,
        lo_open: bool = False, hi_open: bool = False, none: str = "", choices: tuple = ()) -> Any:
    """A declared option: `none` says what None means (for an Optional), lo/hi are inclusive unless
    lo_open/hi_open."""
    return field(default=default, metadata={"help": help, "unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open,
                                            "hi_open": hi_open, "none": none, "choices": tuple(choices)})


@dataclass
class Assembly:
    body: str = opt("default", "the body: default (the bundled mannequin), none (free space), or a mesh file")
    fabric: Optional[str] = opt(None, "override every piece's fabric with this preset (seamsim fabrics)",
                                none="each piece's own")
    cell_cm: Optional[float] = opt(None, "override every piece's grid cell size", "cm", MIN_CELL_M * 100,
                                   MAX_CELL_M * 100, none="each piece's own")
    join: str = opt("bonding", "seam join: bonding particles (the method) or naive (nearest grid particles)",
                    choices=("bonding", "naive"))
    seed: int = opt(0, "seeded jitter of the start positions; 0: none", lo=0, hi=2**31 - 1)
    max_particles: int = opt(DEFAULT_MAX_PARTICLES, "refuse patterns that would need more particles", lo=1)
    export: str = opt("welded", "exported mesh: welded (one connected garment mesh, closed seams share their "
                                "vertices) or pieces (one mesh per piece)", choices=("welded", "pieces"))
    fit_body: bool = opt(False, "a GarmentCode specification: move its panels from GarmentCode's body onto "
                                "the body first (see patterns/FORMAT.md)")
    ring_fit: bool = opt(True, "with a body, a garment whose top ring (a waistband: pieces sewn into a closed loop "
                               "round the trunk) is too tight where it is placed is moved up the body to where it "
                               "fits, and held there while sewing (engine/ringfit.py)")
    ring_fit_all: bool = opt(False, "the ring fit measures every loop round the trunk (a trouser's top under a "
                                     "gathered waistband), and moves the garment once one is over 1 % too tight "
                                     "(engine/ringfit.py ring_shift; measured, not the default)")
    coarse_to_fine: bool = opt(False, "sew and settle on a grid of twice the cell first, then carry that state to "
                                      "the real grid and relax there (engine/multilevel.py)")
    retie_corners: bool = opt(False, "re-tie the bonding particles whose paper ties extrapolate far (sum |w| over 4: "
                                     "a corner or tip of the outline past the last grid nodes) to the particles they "
                                     "see deeper in, by least spread (engine/tiespread.py; measured mixed: opt-in)")


@dataclass
class Integration:
    dt: Optional[float] = opt(None, "time step", "s", 0.0, 0.01, lo_open=True,
                              none="automatic: safety x the stability bound")
    mass_scaling: float = opt(0.9, "quantile of stiffness/mass the automatic step is set by (stiffer particles "
                                   "get inertial mass); 0: off", lo=0.0, hi=1.0)
    safety: float = opt(0.9, "fraction of the stability bound the automatic step uses", lo=0.0,
                        hi=4.0, lo_open=True)
    step_bound: str = opt("lanczos", "the stability bound: lanczos (largest eigenvalue of M^-1 K at the start) or "
                                     "gershgorin (row sums of |K|, about 2x too high)",
                          choices=("lanczos", "gershgorin"))
    gravity: float = opt(G, "gravitational acceleration", "m/s^2", 0.0, 100.0)
    soft_path: Optional[float] = opt(None, "sew on a membrane this times as stiff (grid links, seam springs and "
                                           "pull caps scaled; bending as is), then go on with the real fabric to "
                                           "the real equilibrium (engine/softpath.py): a longer step where the "
                                           "membrane sets it (measured at 1/4: the bundled cotton garments 14-23 % "
                                           "fewer steps, but GarmentCode's circle skirt s012 1.8 x more: opt-in)",
                                     lo=0.0, hi=1.0, lo_open=True,
                                     none="off: the real fabric throughout")
    soft_path_drape: Optional[float] = opt(None, "with soft_path: the drape too starts on the soft membrane, "
                                                 "until its drift first passes the equilibrium test or for at "
                                                 "most this long", "s", 0.0, 3600.0,
                                           none="switch to the real fabric when sewing ends")
    soft_path_gap: float = opt(0.005, "with soft_path: sewing switches to the real fabric once the largest seam gap is "
                                      "below this (the last mm, where a tight garment's fabric is stretched round "
                                      "the body, closes on the real fabric; 0: only when sewing ends)", "m", 0.0, 1.0)


@dataclass
class Staging:
    free_space_gravity: bool = opt(False, "drape under gravity in free space too (with no body nothing holds "
                                          "the garment: off by default)")
    sew_gravity: float = opt(0.0, "fraction of gravity while sewing", lo=0.0, hi=1.0)
    ring_sew_gravity: float = opt(0.0, "fraction of gravity a garment that the ring fit moved up the body sews "
                                       "under, where sew_gravity is 0 (engine/ringfit.py sew_options; 0.3 closed "
                                       "s016's side seams but left s030 sewing: opt-in)", lo=0.0, hi=1.0)
    sew_damping: float = opt(6.0, "mass-proportional damping while sewing (the paper's C = c m)", "1/s", 0.0, 1000.0)
    drape_damping: float = opt(8.0, "damping while draping (settles fast; the equilibrium does not depend on "
                                    "it)", "1/s", 0.0, 1000.0)
    sew_time_max: float = opt(5.0, "hard cap on simulated sewing time; pairs still open then keep pulling (and "
                                   "weld) while draping", "s", 0.0, 3600.0, lo_open=True)
    sew_patience: float = opt(1.0, "after this much sewing the stage also ends once the seams stop closing (the "
                                   "largest gap not 10 % smaller for sew_progress_window) and every open pair "
                                   "pulls at its strain cap; before it, only when every pair is welded", "s", 0.0, 3600.0)
    sew_progress_window: float = opt(0.15, "the largest gap must shrink by 10 % within this time for sewing to go "
                                           "on past sew_patience", "s", 0.0, 60.0, lo_open=True)
    sew_stall_time: Optional[float] = opt(None, "end sewing once it stalls this long: a few pairs open, the "
                                                "largest gap not 10 % smaller (0.15 is the measured setting; "
                                                "it moves the drape)", "s", 0.0, 3600.0, none="off")
    sew_close_tol: Optional[float] = opt(None, "sewing also ends once the largest seam gap is below this (the "
                                               "pairs still open keep pulling, and weld, while draping)", "m",
                                         0.0, 0.1, none="off: only once every pair is welded")
    sew_height_band: Optional[float] = opt(None, "with a body, sewing keeps every piece's centre within this of the "
                                                 "height it is placed at (engine.hold): far-placed panels that hinge "
                                                 "on the seams closing first turned a skirt inside out", "m", 0.0, 10.0,
                                           none="off")
    sew_top_hold: Optional[float] = opt(None, "with a body, sewing holds the top edge of a bottom garment (pants, a "
                                              "skirt: its highest hem points, round the trunk below the chest) at "
                                              "its placed height, per particle: an upward spring on each particle "
                                              "below its start, capped at this many g (engine/tophold.py; "
                                              "GarmentCode attaches that edge to the waist; measured, not the "
                                              "default)", "g", 0.0, 1e4, none="off")
    sew_top_hold_depth: float = opt(0.0, "with sew_top_hold: every particle starting at most this far below the "
                                         "top edge is held too (0: the edge's own particles)", "m", 0.0, 2.0)
    sew_centre_band: Optional[float] = opt(None, "with a body, sewing keeps the whole garment's centre of mass from "
                                                 "going more than this below where it starts, moved back rigidly "
                                                 "(engine.hold): the body's push on pants squeezed round the hips slid "
                                                 "them 46 cm down it (measured, not the default: engine/hold.py)", "m",
                                           0.0, 10.0, none="off")
    sew_thin_skin: bool = opt(False, "a sew not closing with every gap below 1 cm starts the skin's thinning "
                                     "(skin_drape) then and sews on for its ramp and a progress window "
                                     "(engine.simulate Stages._thin_skin_to_close; measured, not the default)")
    sew_height_group: bool = opt(False, "the height band holds the centre of all pieces placed on the body together, "
                                        "not each piece's")
    sew_stall_open: float = opt(0.02, "a stalled sew has at most this fraction of the pairs open", lo=0.0, hi=1.0)
    kinetic_damping: bool = opt(False, "drape with kinetic damping (dynamic relaxation): every velocity is set to "
                                       "zero each time the kinetic energy has passed a peak")
    drape_relaxation: bool = opt(False, "drape by dynamic relaxation (engine.relax) until the drift first passes "
                                        "the equilibrium test: every velocity is set to zero once the kinetic energy "
                                        "of the chunks' mean motion has passed a peak, under relax_damping instead of "
                                        "drape_damping (with a body; free space drapes as without)")
    drape_damping_relative: bool = opt(False, "with a body, the drape's damping acts on the vertical velocity "
                                              "relative to the garment's mean (per chunk): a garment sliding or "
                                              "falling as a whole moves at g, not at the damping's terminal speed "
                                              "g/c; the equilibrium is the same")
    relax_damping: float = opt(2.0, "mass-proportional damping while draping by relaxation", "1/s", 0.0, 1000.0)
    drape_time_max: float = opt(6.0, "cap on simulated draping time", "s", 0.0, 3600.0, lo_open=True)
    drape_time_min: float = opt(0.3, "simulated draping time before equilibrium may end the run", "s", 0.0, 3600.0)
    ramp_time: float = opt(0.15, "the seam pull and the chains' rest length ramp in over this time", "s", 0.0,
                           60.0, lo_open=True)


@dataclass
class Seams:
    close_speed: float = opt(0.5, "the seam pull cap drives a piece at about this speed", "m/s", 0.0, 100.0,
                             lo_open=True)
    cap_doubling_time: float = opt(0.1, "the pull cap doubles this often while seams stay open", "s", 0.0, 60.0,
                                   lo_open=True)
    held_doubling_time: Optional[float] = opt(None, "while sewing, an open pair closing slower than a quarter of "
                                                    "close_speed (held by the body or its fabric) has its pull cap "
                                                    "double this often besides (engine.integrator.HeldGrowth)", "s",
                                              0.0, 60.0, lo_open=True, none="off: every cap doubles on the "
                                                                              "common schedule alone")
    seam_strain_cap: float = opt(0.1, "the pull never strains the fabric by more than this (fraction)", lo=0.0,
                                 hi=10.0, lo_open=True)
    weld_tol: float = opt(1e-3, "a bonding pair closed to this is welded", "m", 0.0, 0.1, lo_open=True)
    weld_factor: float = opt(0.5, "weld stiffness / stiffest structural spring of the two pieces", lo=0.0,
                             hi=100.0, lo_open=True)
    seam_integral_rate: float = opt(10.0, "welded pairs' and chains' multipliers learn their load at this rate (draping: at "
                                          "most the damping rate; faster, a seam-held mode rings up)",
                                    "1/s", 0.0, 1000.0)
    seam_thread: bool = opt(True, "equal seams get a chain too: a sewn seam keeps its length l_s")
    seam_line_compression: bool = opt(True, "seam chains also resist compression (a stitched seam hardly "
                                            "gathers)")
    seam_line_push: float = opt(0.25, "seam chains' multipliers push with at most this x the cap against a "
                                      "compression beyond seam_line_push_slack, draping (seam_line_push_sew: "
                                      "sewing too; 0: they only pull)", lo=0.0, hi=10.0)
    seam_line_push_slack: float = opt(0.005, "seam chains' multipliers push only against a compression beyond this "
                                             "strain (with seam_line_push > 0; 0: any compression, which buckles "
                                             "the fabric beside every slightly short seam)", lo=0.0, hi=0.5)
    seam_line_push_sew: bool = opt(False, "the seam lines push while sewing too (with seam_line_push > 0; it "
                                          "lengthens the drapes: the T-shirt 7,296 steps against 5,376)")
    weld_load_factor: float = opt(4.0, "welded pairs and chains carry at most this x the seam's strain-cap force",
                                  lo=0.0, hi=1000.0)
    pair_windup_time: Optional[float] = opt(None, "draping, a welded pair above the learning band whose gap "
                                                  "has not fallen 10 % within this time (0.2 measured) while its "
                                                  "multiplier changed stops learning (engine.windup)", "s", 0.0, 60.0,
                                            lo_open=True, none="off: multipliers grow up to their cap")
    projection_iters: int = opt(0, "Gauss-Seidel sweeps of the welded-pair / eased-chain constraints per step",
                                lo=0, hi=100)
    seam_dt_budget: float = opt(4.0, "seam springs may raise a tie's stiffness/mass to (1 + this) x the "
                                     "fabric's max", lo=0.0, hi=1000.0)
    chain_factor: float = opt(3.0, "eased seams: chain stiffness / stiffest spring, per 5 % of ease", lo=0.0,
                              hi=1000.0)


@dataclass
class Contact:
    air_drag: bool = opt(True, "quadratic air drag on each particle's area")
    self_collision: bool = opt(True, "cloth self-collision (layers do not pass through each other)")
    skin: float = opt(0.004, "collision offset from the body surface", "m", 0.0, 0.1)
    skin_drape: Optional[float] = opt(0.001, "the skin the drape ends on (engine.skinramp): sewing keeps `skin`; as "
                                             "the drape starts (or per skin_ramp_after) the collision offset thins "
                                             "to this (never above `skin`) over skin_ramp_time, and the run ends on "
                                             "the equilibrium test at this skin (each girth 2 pi x the difference "
                                             "shorter)", "m", 0.0, 0.1, none="off: `skin` throughout")
    skin_ramp_time: float = opt(0.1, "with skin_drape: the time over which the skin thins", "s", 0.0, 60.0)
    skin_ramp_after: float = opt(0.0, "with skin_drape: the skin starts to thin after this much draping, or once "
                                      "the drift first passes the equilibrium test if sooner (past drape_time_max: "
                                      "only then)", "s", 0.0, 3600.0)
    outline_contact: bool = opt(False, "the seams' and hems' embedded points collide with the body too (they "
                                       "lie up to ~3 mm below the particles where the cloth bends): with a "
                                       "thin skin (1 mm) tight waists sit at their length")
    contact_plane: float = opt(0.0, "a particle in contact with the body keeps its contact's tangent plane for "
                                    "the next steps while it stays within this distance of the contact point "
                                    "(engine.body.collide_body_planes: no field samples for resting contacts); "
                                    "0: off", "mm", 0.0, 5.0)
    self_contact_band: bool = opt(False, "the seams' and hems' embedded points (the outline band's outer corners) "
                                         "collide with other cloth particles too (engine.bandcontact)")
    self_contact_band_sew_only: bool = opt(False, "with self_contact_band: the band's contact only while "
                                                  "sewing, where the crossings form (off from the drape's "
                                                  "start); measured no better (engine/bandcontact.py)")
    fold_guard: float = opt(0.0, "a seam folded flat into a fin: the rows either side of it, excluded from "
                                 "each other, keep at least this gap along their outer rows (engine/selfcontact.py "
                                 "fold_guard); 0: off", "cells", 0.0, 1.0)
    seam_bending: float = opt(0.0, "a welded seam bends like its fabric: a bending stencil across each closed "
                                   "bonding pair at this multiple of the fabric's own stiffness, flat at rest "
                                   "(engine/seamhinge.py); 0: off (a seam is a free hinge)", "x fabric", 0.0, 100.0)
    seam_bending_open: float = opt(180.0, "with seam_bending: the seam bending acts only where a seam has folded "
                                          "sharper than this angle between its two sides (180: always, a flat "
                                          "rest; 90: only a seam folding towards a fin)", "deg", 0.0, 180.0)
    seam_bending_rest: str = opt("flat", "with seam_bending: the hinges' rest shape: flat (180 deg), weld (the "
                                         "fold each pair had when it welded, both ways) or weld_fold (only folding "
                                         "sharper than at the weld: a fin closing; engine/seamhinge.py)",
                                 choices=("flat", "weld", "weld_fold"))
    untangle_iters: int = opt(0, "cloth that has passed through cloth is moved back: after every chunk up to this "
                                 "many intersection-contour-minimization passes over the grid cells' crossings "
                                 "(engine/untangle.py); 0: off", "passes", 0, 1000)
    untangle_step: float = opt(0.05, "with untangle_iters: each pass moves a crossing edge and triangle apart by "
                                     "up to this", "cells", 0.0, 1.0, lo_open=True)
    untangle_every: int = opt(4, "with untangle_iters: look for crossings after every this many chunks, and after "
                                 "every chunk while the last look found some (a look costs ~7 ms on the T-shirt's "
                                 "12k triangles, a chunk of its steps ~25 ms)", "chunks", 1, 1000)
    untangle_excluded: bool = opt(True, "with untangle_iters: crossings between particles the self-contact excludes "
                                        "(grid neighbours, across a seam within two cells) are untangled too")
    untangle_band: bool = opt(False, "with untangle_iters: the mesh untangled is the exported one (the grid cells "
                                     "and the outline band's triangles, the closed seams welded), not the grid "
                                     "cells only")
    friction: Optional[float] = opt(None, "Coulomb friction against the body (static: 1.2 x)", lo=0.0, hi=10.0,
                                    none="the fabric's")
    static_friction: float = opt(1.2, "static / kinetic friction coefficient against the body (a contact sticks "
                                      "while its tangential speed change is within static x the normal one)",
                                 lo=1.0, hi=10.0)
    sew_friction: float = opt(0.0, "friction while sewing and while any pair is open (pieces slide over the "
                                   "body)", lo=0.0, hi=10.0)
    route_square: bool = opt(True, "a far pair routed round the body goes round square to its seam's own "
                                    "line (engine.route), not along it: that slid a shoulder seam off the shoulder")
    route_side: bool = opt(False, "a seam routed round the body closes on the side away from the fabric that "
                                  "joins its two sides (engine.route); off: each pair's shortest way round")
    route_cleft: bool = opt(False, "on a body whose thighs touch, a pair routed round it whose line is deepest "
                                    "below the crotch takes its shortest way out, not one square to its seam "
                                    "(engine.route, engine/legcleft.py; measured, not the default)")
    route_keep: bool = opt(True, "a pair routed round the body keeps its way round (within 60 deg of the way it "
                                  "last went, where one leads out: engine.route) until it is near, welded or clear")


@dataclass
class Equilibrium:
    eq_speed: float = opt(0.01, "the eq_quantile of the particles' drift speeds must stay below this (0: the "
                                "run never settles)", "m/s", 0.0, 100.0)
    eq_quantile: float = opt(0.99, "quantile of the drift speeds held to eq_speed", lo=0.0, hi=1.0, lo_open=True)
    eq_speed_max: float = opt(0.1, "the fastest particle's drift speed must stay below this", "m/s", 0.0, 100.0)
    eq_window: float = opt(0.02, "simulated time over which drift speeds are measured", "s", 0.0, 60.0,
                           lo_open=True)
    eq_span: Optional[float] = opt(0.1, "with a body, the drift speeds' eq_quantile and max are measured over "
                                         "the last eq_span of simulated time, checked every eq_window (the "
                                         "window's own max stays below eq_speed_max too): a ring of a few tenths "
                                         "of a mm near "
                                         "the window's period is not drift (engine.drift.SpanDrift)", "s", 0.0, 60.0,
                                   lo_open=True, none="off: over each eq_window alone (before session 13)")
    eq_time: float = opt(0.2, "simulated time the drift must stay below the bounds", "s", 0.0)


@dataclass
class Run:
    chunk: int = opt(64, "steps between checks (stability, stage, equilibrium)", "steps", 1, 1_000_000)
    max_speed: float = opt(50.0, "beyond this speed the run is unstable (a back-off)", "m/s", 0.0, 1e4,
                           lo_open=True)
    max_backoffs: int = opt(4, "back-offs (h halved, the last good state restored) before the run fails", lo=0,
                            hi=100)
    wall_cap_s: Optional[float] = opt(None, "wall-time cap of the simulation", "s", 0.0, lo_open=True,
                                      none="no cap")
    threads: int = opt(0, "numba threads for the step; 0: automatic (1 or all cores, whichever the run's "
                          "own chunks measure faster)", lo=0, hi=1024)


SIM_GROUPS: tuple[type, ...] = (Integration, Staging, Seams, Contact, Equilibrium, Run)
GROUPS: tuple[type, ...] = (Assembly,) + SIM_GROUPS


def _checked(obj: Any) -> None:
    for f in dataclasses.fields(obj):
        if f.metadata:
            check(f.name, getattr(obj, f.name))


@dataclass
class SimOptions(Integration, Staging, Seams, Contact, Equilibrium, Run):
    """The simulation's options: every field of the simulation groups, flat (engine.simulate)."""

    def __post_init__(self) -> None:
        _checked(self)


@dataclass
class AssembleOptions(Assembly):
    """What engine.assemble builds (the Assembly group) and how it simulates it (sim)."""

    sim: SimOptions = field(default_factory=SimOptions)

    def __post_init__(self) -> None:
        _checked(self)


def _specs() -> dict[str, tuple[type, dataclasses.Field, Any]]:
    """name -> (group, field, resolved type) of every declared option."""
    out = {}
    for g in GROUPS:
        hints = typing.get_type_hints(g)
        for f in dataclasses.fields(g):
            out[f.name] = (g, f, hints[f.name])
    return out


SPECS = _specs()


def _base(tp: Any) -> tuple[type, bool]:
    """(scalar type, optional) of a declared type."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return (args[0], True) if args else (tp, False)


def _num(v: float) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def bounds_text(name: str, cap: Optional[float] = None) -> str:
    """The bounds of an option with its unit: '(0, 0.01] s', '>= 0 s', 'one of bonding, naive'.
    cap: a tighter upper bound (inclusive) a service imposes (see rest_model)."""
    md = dict(SPECS[name][1].metadata)
    if cap is not None and (md["hi"] is None or cap < md["hi"]):
        md.update(hi=cap, hi_open=False)
    lo, hi = md["lo"], md["hi"]
    if md["choices"]:
        return "one of " + ", ".join(md["choices"])
    if lo is None and hi is None:
        return ""
    if hi is None:
        text = f"> {_num(lo)}" if md["lo_open"] else f">= {_num(lo)}"
    elif lo is None:
        text = f"< {_num(hi)}" if md["hi_open"] else f"<= {_num(hi)}"
    else:
        text = f"{'(' if md['lo_open'] else '['}{_num(lo)}, {_num(hi)}{')' if md['hi_open'] else ']'}"
    return text + (f" {md['unit']}" if md["unit"] else "")


def check(name: str, value: Any) -> Any:
    """value, if it is a valid value of option `name`; else ValueError naming the option and its bounds."""
    _, f, tp = SPECS[name]
    md = f.metadata
    scalar, optional = _base(tp)
    if value is None:
        if optional:
            return value
        raise ValueError(f"option {name}: a value is required")
    if scalar is bool:
        if not isinstance(value, bool):
            raise ValueError(f"option {name}: must be true or false, not {value!r}")
        return value
    if scalar in (int, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and (scalar is float or
                                                                                 float(value).is_integer())
        if not ok or not math.isfinite(value):
            raise ValueError(f"option {name}: must be a finite {'integer' if scalar is int else 'number'}, "
                             f"not {value!r}")
        lo, hi = md["lo"], md["hi"]
        if ((lo is not None and (value < lo or (md["lo_open"] and value == lo)))
                or (hi is not None and (value > hi or (md["hi_open"] and value == hi)))):
            raise ValueError(f"option {name}: {_num(value)} is outside {bounds_text(name)}")
        return value
    if md["choices"] and value not in md["choices"]:
        raise ValueError(f"option {name}: {value!r} is not {bounds_text(name)}")
    return value


def help_text(name: str) -> str:
    """The help line of an option: what it does, its bounds with unit, its default."""
    f = SPECS[name][1]
    md = f.metadata
    bits = [bounds_text(name)] if bounds_text(name) and not md["choices"] else []
    d = f.default
    if d is None and md["none"]:
        bits.append(f"default: {md['none']}")
    elif d is not None and not isinstance(d, bool):
        unit = f" {md['unit']}" if md["unit"] and isinstance(d, (int, float)) else ""
        bits.append(f"default {d:g}{unit}" if isinstance(d, float) else f"default {d}{unit}")
    return md["help"] + (f" ({'; '.join(bits)})" if bits else "")


def describe(caps: Optional[dict[str, float]] = None) -> list[dict]:
    """One dict per option: name, group, type, default, unit, lo, hi, open ends, choices, help, none,
    bounds (text). caps: tighter upper bounds (as rest_model takes them), applied to hi and bounds."""
    out = []
    for name, (g, f, tp) in SPECS.items():
        scalar, optional = _base(tp)
        md = f.metadata
        hi, hi_open = md["hi"], md["hi_open"]
        cap = (caps or {}).get(name)
        if cap is not None and (hi is None or cap < hi):
            hi, hi_open = cap, False
        out.append({"name": name, "group": g.__name__.lower(), "type": scalar.__name__, "optional": optional,
                    "default": f.default if f.default is not dataclasses.MISSING else None, "unit": md["unit"],
                    "lo": md["lo"], "hi": hi, "lo_open": md["lo_open"], "hi_open": hi_open,
                    "choices": list(md["choices"]), "none": md["none"], "help": md["help"],
                    "bounds": bounds_text(name, cap)})
    return out


def options_from_flat(values: dict[str, Any]) -> AssembleOptions:
    """AssembleOptions from one flat mapping of option names (unknown names: ValueError); the rest
    keep their defaults."""
    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise ValueError(f"unknown option(s): {', '.join(unknown)}")
    asm = {k: v for k, v in values.items() if SPECS[k][0] is Assembly}
    sim = {k: v for k, v in values.items() if SPECS[k][0] is not Assembly}
    return AssembleOptions(**asm, sim=SimOptions(**sim))


TRUE_WORDS, FALSE_WORDS = ("1", "true", "on", "yes"), ("0", "false", "off", "no")


def parse_setting(text: str, sim_only: bool = True) -> tuple[str, Any]:
    """(name, value) of a `KEY=VALUE` setting (the tools' --set): VALUE read with the option's type
    (a bool: true/false, 1/0, on/off; an Optional: none) and checked against its bounds. ValueError
    naming the problem: no '=', an unknown option (sim_only: or an Assembly one), a bad value."""
    name, sep, raw = text.partition("=")
    name, raw = name.strip().replace("-", "_"), raw.strip()
    if not sep or not name:
        raise ValueError(f"setting {text!r}: expected KEY=VALUE")
    if name not in SPECS or (sim_only and SPECS[name][0] is Assembly):
        raise ValueError(f"setting {text!r}: unknown {'simulation ' if sim_only else ''}option {name!r}")
    scalar, optional = _base(SPECS[name][2])
    if optional and raw.lower() == "none":
        return name, check(name, None)
    if scalar is bool:
        if raw.lower() not in TRUE_WORDS + FALSE_WORDS:
            raise ValueError(f"setting {text!r}: option {name} is true or false")
        return name, raw.lower() in TRUE_WORDS
    try:
        value = scalar(raw)
    except ValueError:
        raise ValueError(f"setting {text!r}: option {name} is a{'n integer' if scalar is int else ' number'}")
    return name, check(name, value)


# --------------------------------------------------------------------------------------------
# CLI


def _cli_type(name: str, scalar: type):
    def parse(text: str):
        try:
            v = scalar(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a{'n integer' if scalar is int else ' number'}: {text!r}")
        try:
            return check(name, v)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e).split(": ", 1)[1])
    parse.__name__ = scalar.__name__
    return parse


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_cli_flags(parser: argparse.ArgumentParser, groups: tuple[type, ...] = GROUPS,
                  only: Optional[set[str]] = None) -> None:
    """One argparse flag per option (--sew-damping; booleans --air-drag / --no-air-drag), in one
    argument group per option group (only: just these options). Flags not given stay out of the
    namespace (options_from_args then keeps the defaults)."""
    for g in groups:
        ag = parser.add_argument_group(f"{g.__name__.lower()} options")
        for name, (owner, f, tp) in SPECS.items():
            if owner is not g or (only is not None and name not in only):
                continue
            scalar, _ = _base(tp)
            kw: dict[str, Any] = {"default": argparse.SUPPRESS, "dest": name,
                                  "help": help_text(name).replace("%", "%%")}
            if scalar is bool:
                kw.update(action=argparse.BooleanOptionalAction)
                kw["help"] += f" (default: {'on' if f.default else 'off'})"
            elif f.metadata["choices"]:
                kw.update(choices=f.metadata["choices"])
            elif scalar in (int, float):
                kw.update(type=_cli_type(name, scalar), metavar=scalar.__name__.upper())
            ag.add_argument(flag(name), **kw)


def options_from_args(args: argparse.Namespace) -> AssembleOptions:
    """AssembleOptions from the flags add_cli_flags added (those not given keep their defaults)."""
    return options_from_flat({k: v for k, v in vars(args).items() if k in SPECS})


# --------------------------------------------------------------------------------------------
# REST


MAX_TEXT = 200  # characters of a free-text option (a fabric name, a body) in a REST request


def rest_model(model_name: str = "AssembleRequest", /, include: Optional[set[str]] = None,
               exclude: frozenset = frozenset(), caps: Optional[dict[str, float]] = None, base: Any = None,
               module: Optional[str] = None, **extra: Any) -> Any:
    """A pydantic model with one field per option (all optional: a field left out keeps the engine's
    default, shown in the schema), bounded as declared: a value outside answers 422 with pydantic's
    message ("Input should be greater than 0"). include: only these options; exclude: not these;
    caps: tighter upper bounds a service imposes (option -> max, inclusive; never looser than declared);
    base: a pydantic base class (its fields come first); module: the module the model is said to live
    in (where pickle finds it: the caller's); extra: more fields, as pydantic.create_model takes them
    ((type, Field(...)) per name), e.g. a service's own. Free text is at most MAX_TEXT characters.
    `options_from_flat(m.model_dump(exclude_unset=True))` turns a request into AssembleOptions."""
    from pydantic import ConfigDict, Field, create_model
    fields: dict[str, Any] = {}
    for opt_name, (g, f, tp) in SPECS.items():
        if (include is not None and opt_name not in include) or opt_name in exclude:
            continue
        md = f.metadata
        scalar, optional = _base(tp)
        kw: dict[str, Any] = {"description": help_text(opt_name),
                              "json_schema_extra": {"group": g.__name__.lower(), "unit": md["unit"]}}
        if scalar is str and not md["choices"]:
            kw["max_length"] = MAX_TEXT
        if scalar in (int, float):
            hi, hi_open = md["hi"], md["hi_open"]
            if caps and opt_name in caps and (hi is None or caps[opt_name] < hi):
                hi, hi_open = caps[opt_name], False
                kw["description"] += f" (at most {_num(hi)} here)"
            for key, val, open_ in (("g", md["lo"], md["lo_open"]), ("l", hi, hi_open)):
                if val is not None:
                    kw[key + ("t" if open_ else "e")] = val
        ann: Any = scalar
        if md["choices"]:
            ann = typing.Literal[md["choices"]]
        if optional:
            ann = Optional[ann]
        fields[opt_name] = (ann, Field(f.default, **kw))
    fields.update(extra)
    if base is not None:
        return create_model(model_name, __base__=base, __module__=module, **fields)
    return create_model(model_name, __config__=ConfigDict(extra="forbid"), __module__=module, **fields)
