"""Benchmarks of the engine: `seamsim bench [--quick] [--out DIR]` (see README.md here).

Numbers, not pass/fail tests: run time against error, bonding against the naive join,
stability, throughput (and NVIDIA Warp side by side). Entry point: run_bench(cfg, out).
"""

from .config import FULL, PRESETS, QUICK, SECTIONS, TINY, BenchConfig, GarmentSweep, StabilityConfig, ThroughputConfig
from .run import main, run_bench

__all__ = ["BenchConfig", "GarmentSweep", "StabilityConfig", "ThroughputConfig", "FULL", "QUICK", "TINY", "PRESETS",
           "SECTIONS", "run_bench", "main"]
