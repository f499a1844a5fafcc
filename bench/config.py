"""Every size of the benchmark in one place: tune the run time here.

Three presets: FULL (`seamsim bench`, designed for ~15-20 min on 2 cores at the engine's speed of
2026-12; the cost of a garment run grows like b^-3: particles b^-2 times steps b^-1), QUICK
(`seamsim bench --quick`, < 3 min) and TINY (tests/test_bench.py, seconds). A preset is a plain
frozen dataclass: `dataclasses.replace(QUICK, sections=("pareto",))` makes a variant.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

SECTIONS = ("pareto", "join", "stability", "throughput", "warp", "garments", "batch", "real")


@dataclass(frozen=True)
class GarmentSweep:
    """One bundled pattern of sections 1 and 2 (run time against error, bonding against naive)."""

    pattern: str  # bundled pattern name (engine.catalogue.bundled_patterns) or a file path
    cells: tuple[float, ...]  # cm, swept with every safety
    safeties: tuple[float, ...]  # SimOptions.safety
    ref: tuple[float, float]  # (cell cm, safety) of the reference run the errors are measured against
    naive_cells: tuple[float, ...] = ()  # join="naive" grids (run at the default safety)
    run_default: bool = True  # also run the default setting (else the table shows the nearest run)


@dataclass(frozen=True)
class StabilityConfig:
    """Section 3: a small sewn scene swept over step size, stiffness, mass and seam pull."""

    scene_cell_cm: float = 1.0  # the two-panel scene (bench.stability.two_panels)
    dt_factors: tuple[float, ...] = (0.25, 0.5, 0.9, 1.0, 1.5, 2.0, 4.0)  # h / automatic bound (safety 1)
    stiffness_scales: tuple[float, ...] = (0.1, 1.0, 10.0, 100.0)  # x kx, ky, kd1, kd2
    mass_scales: tuple[float, ...] = (0.3, 1.0, 2.0, 4.0)  # x mass (silk-light .. denim-heavy)
    close_speeds: tuple[float, ...] = (0.1, 0.5, 2.0, 8.0)  # SimOptions.close_speed, m/s
    strain_caps: tuple[float, ...] = (0.02, 0.1, 0.3)  # SimOptions.seam_strain_cap
    sew_time_max: float = 0.6  # s simulated, per cell
    drape_time_max: float = 0.6
    case_wall_cap_s: float = 60.0  # a cell slower than this is recorded as failed (wall-time cap)
    adversarial: bool = True
    adversarial_drape_s: float = 1.0
    energy_steps: int = 200_000  # undamped leapfrog, energy drift per 1e5 steps
    energy_grid: int = 16  # n x n free sheet


@dataclass(frozen=True)
class ThroughputConfig:
    """Section 4: kernel and step throughput, scaling, optional passes, NVIDIA Warp side by side."""

    grids: tuple[int, ...] = (64, 128, 256, 512)  # n x n particles, grid_forces_soa
    threads: tuple[int, ...] = (1, 2)
    thread_grids: tuple[int, ...] = (128, 256)  # free sheets stepped by the Integrator, threads 1 / 2 / auto
    thread_chunks: int = 48  # timed chunks per row (the automatic row probes the other count once in 32)
    min_time_s: float = 0.3  # each kernel timing repeats until it has run this long (best of 3)
    step_grids: tuple[int, ...] = (32, 64, 128)  # full simulate() steps of a free sheet
    step_count: int = 512
    sphere_subdivisions: tuple[int, ...] = (2, 3, 4, 5)  # icosphere bodies: 320 .. 10,240 triangles
    default_body: bool = True  # the mannequin too
    body_sheet: int = 40  # n x n sheet dropped on each body
    pass_pattern: str = "tube"  # the scene of the on/off comparison of the optional passes
    pass_cell_cm: float = 2.0
    passes: tuple[str, ...] = ("all on", "no body collision", "no self collision", "no bending", "no air drag",
                               "sleeping")
    pass_time_caps: Optional[tuple[float, float]] = None  # (sew, drape) s simulated; None: the engine's
    warp_grids: tuple[int, ...] = (64, 128)
    warp_steps: int = 200


@dataclass(frozen=True)
class BatchConfig:
    """Section 6 (bench/batchbench.py): `seamsim batch` of every pattern in every fabric, local pool and Ray."""

    patterns: tuple[str, ...] = ("tube", "tshirt")
    fabrics: tuple[str, ...] = ("cotton", "11oz-black-denim")
    dispatch_jobs: int = 10  # tiny jobs (one per fabric preset) that time the dispatch overhead
    cell_cm: Optional[float] = None  # None: each pattern's own
    wall_cap_s: float = 300.0
    workers: Optional[int] = None  # None: one per core
    ray: bool = True  # also with --ray local (when ray is installed)
    capped_s: Optional[float] = 80.0  # a sizing row for jobs that run to this wall cap (the GarmentCode corpus)


@dataclass(frozen=True)
class RealPatternsConfig:
    """Section 7 (bench/realpatterns.py): GarmentCode designs assembled on GarmentCode's mean body."""

    folders: tuple[str, ...] = ("tests/data/garmentcode/sampled", "tests/data/garmentcode")  # *.json, checkout-relative
    only: Optional[tuple[str, ...]] = None  # design-name prefixes (None: every file)
    body: str = "tests/data/bodies/garmentcode_mean_all.obj"  # checkout-relative, or a body name
    cap_s: float = 60.0  # CPU seconds per design (45 designs x 60 s / 2 cores: ~25 min at most)
    fit_body: bool = False
    workers: Optional[int] = None  # None: one per core
    build_only: bool = False  # convert and build only (seconds)


@dataclass(frozen=True)
class BenchConfig:
    name: str
    garments: tuple[GarmentSweep, ...]
    stability: StabilityConfig = field(default_factory=StabilityConfig)
    throughput: ThroughputConfig = field(default_factory=ThroughputConfig)
    body: str = "default"  # the mannequin of sections 1 and 2
    default_cell: float = 1.0  # the engine's default setting, labelled in the plots
    default_safety: float = 0.9
    case_wall_cap_s: float = 300.0  # SimOptions.wall_cap_s of every garment run
    garment_time_caps: Optional[tuple[float, float]] = None  # (sew, drape) s simulated; None: the engine's
    batch: BatchConfig = field(default_factory=BatchConfig)
    real: RealPatternsConfig = field(default_factory=RealPatternsConfig)
    sections: tuple[str, ...] = SECTIONS


# Measured 2026-12-13 on one core (s, safety 0.9, engine at 19802b6): tube b=1 7, t-shirt b=1 9.4,
# skirt b=1 ~85 (its darts need b <= 1.5 cm); the previous full preset ran in 5.6 min. This one adds the
# finer references (tube 0.5 cm, t-shirt 0.7 cm) and the skirt at b = 1: ~15 min.
FULL = BenchConfig(
    name="full",
    garments=(
        GarmentSweep("tube", cells=(3.0, 2.0, 1.5, 1.0, 0.7), safeties=(0.45, 0.9, 1.2), ref=(0.5, 0.45),
                     naive_cells=(3.0, 2.0, 1.5, 1.0, 0.7)),
        GarmentSweep("skirt", cells=(1.5, 1.0), safeties=(0.9,), ref=(1.0, 0.45), naive_cells=(1.5,)),
        GarmentSweep("tshirt", cells=(3.0, 2.0, 1.5, 1.0), safeties=(0.9, 1.2), ref=(0.7, 0.45),
                     naive_cells=(2.0, 1.5, 1.0)),
    ),
    case_wall_cap_s=600.0,
)

QUICK = BenchConfig(
    name="quick",
    garments=(GarmentSweep("tube", cells=(3.0, 2.0), safeties=(0.45, 0.9, 1.2), ref=(1.5, 0.45),
                           naive_cells=(3.0, 2.0), run_default=False),),
    stability=StabilityConfig(dt_factors=(0.5, 1.0, 2.0, 4.0), stiffness_scales=(0.1, 1.0, 10.0),
                              mass_scales=(0.3, 1.0, 4.0), close_speeds=(0.5, 4.0), strain_caps=(0.1, 0.3),
                              sew_time_max=0.3, drape_time_max=0.3, case_wall_cap_s=20.0,
                              adversarial_drape_s=0.5, energy_steps=100_000),
    throughput=ThroughputConfig(grids=(64, 128), min_time_s=0.15, step_grids=(32, 64), step_count=256,
                                sphere_subdivisions=(2, 4), default_body=False, body_sheet=24,
                                pass_cell_cm=3.0, warp_grids=(64,), warp_steps=100, thread_grids=(64,),
                                thread_chunks=8),
    batch=BatchConfig(patterns=("tube",), fabrics=("cotton", "11oz-black-denim"), cell_cm=2.0, wall_cap_s=60.0),
    default_cell=1.0,
    case_wall_cap_s=60.0,
    real=RealPatternsConfig(build_only=True, only=("s00",)),  # quick: converts and builds 10 designs (~15 s)
    sections=("pareto", "join", "stability", "throughput", "warp", "batch", "real"),  # not "garments": minutes
)

TINY = replace(
    QUICK, name="tiny",
    garments=(GarmentSweep("tube", cells=(3.0,), safeties=(0.9,), ref=(3.0, 0.45), naive_cells=(3.0,),
                           run_default=False),),
    stability=StabilityConfig(scene_cell_cm=2.0, dt_factors=(1.0, 4.0), stiffness_scales=(1.0,), mass_scales=(1.0,),
                              close_speeds=(0.5,), strain_caps=(0.1,), sew_time_max=0.1, drape_time_max=0.1,
                              case_wall_cap_s=10.0, adversarial=False, energy_steps=5_000, energy_grid=6),
    throughput=ThroughputConfig(grids=(16,), threads=(1,), min_time_s=0.01, step_grids=(8,), step_count=64,
                                thread_grids=(8,), thread_chunks=3,
                                sphere_subdivisions=(1,), default_body=False, body_sheet=8, pass_cell_cm=3.0,
                                passes=("all on", "no bending", "sleeping"), pass_time_caps=(0.2, 0.2),
                                warp_grids=(8,), warp_steps=5),
    case_wall_cap_s=30.0,
    garment_time_caps=(0.3, 0.3),
    sections=("pareto", "join", "stability", "throughput"),
)

PRESETS = {"full": FULL, "quick": QUICK, "tiny": TINY}
