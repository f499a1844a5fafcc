"""seamsim engine: sewing patterns -> square-grid particles + bonding particles -> leapfrog drape.

Pipeline (one module per stage of docs/METHOD.md, see README):
pattern (schema, validation) -> discretize (square grid, masses, links) -> seams (bonding
particles, ties) -> model (flat arrays, built once, read-only) -> state (what a run changes) ->
integrator + step (state -> state, over the kernels), staged by simulate -> tension/export.
Options: engine.options (declared once).

The public API is `__all__` below: `from engine import assemble, AssembleOptions` (or from the module
that defines a name, `from engine.assemble import assemble`). The service (server/) and the command
line (seamsim/) use nothing else; tests/test_layers.py checks it. The engine imports neither of them.
Names load lazily (importing `engine` stays cheap for `seamsim validate`); `engine.assemble` and
`engine.simulate` are the functions, their modules are `sys.modules["engine.assemble"]`, ...
"""

from __future__ import annotations

import importlib
import sys
import types

__version__ = "0.1.0"


# run_steps (step.py) and every module its kernels come from (tests/test_layers.py checks the closure)
KERNEL_SOURCES = ("kernels.py", "body.py", "step.py", "selfcontact.py", "bandcontact.py", "exclusion.py",
                  "outline_contact.py", "seamhinge.py", "tophold.py")


def _guard_numba_cache() -> None:
    """Drop numba's on-disk cache when any kernel source changed.

    numba keys a cached function on its own file only: run_steps (step.py) compiles in the kernels of
    every module it imports from (KERNEL_SOURCES), and a stale cached copy of it crashes, or runs the
    old code, after those change (bandcontact.py and exclusion.py were missing until session 15: an
    edit to them left the cached run_steps as it was). One hash over the kernel files, stored beside
    the cache, decides.
    """
    import hashlib
    from pathlib import Path

    here = Path(__file__).parent
    cache = here / "__pycache__"
    h = hashlib.sha256()
    for name in KERNEL_SOURCES:
        p = here / name
        if p.exists():
            h.update(p.read_bytes())
    stamp = cache / "seamsim-kernels.sha256"
    digest = h.hexdigest()
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        cache.mkdir(exist_ok=True)
        # the bench and the tests of a source checkout compile loops over these kernels too
        for d in (cache, here.parent / "bench" / "__pycache__", here.parent / "tests" / "__pycache__"):
            for f in list(d.glob("*.nbi")) + list(d.glob("*.nbc")):
                f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:  # read-only install: numba falls back to its own cache locator
        pass


_guard_numba_cache()


# public name -> the module that defines it
_API: dict[str, str] = {
    **dict.fromkeys(["assemble", "prepare", "AssembleOptions", "Assembly"], "assemble"),
    **dict.fromkeys(["bundled_patterns", "patterns_dir", "resolve_pattern_path"], "catalogue"),
    **dict.fromkeys(["Pattern", "PatternGeom", "PatternError", "Problem", "check_pattern", "load_pattern",
                     "read_pattern_json", "estimate_particles", "DEFAULT_MAX_PARTICLES", "MIN_CELL_M",
                     "MAX_CELL_M", "MAX_JSON_DEPTH", "check_json_depth"], "pattern"),
    **dict.fromkeys(["Model", "build_model"], "model"),
    **dict.fromkeys(["State"], "state"),
    **dict.fromkeys(["Integrator", "Control"], "integrator"),
    **dict.fromkeys(["rest_model", "options_from_flat", "options_from_args", "add_cli_flags", "describe"], "options"),
    **dict.fromkeys(["SeamError"], "seams"),
    **dict.fromkeys(["warm_visibility"], "visibility"),
    **dict.fromkeys(["simulate", "SimOptions", "SimResult", "Progress", "SimulationError", "Cancelled",
                     "warm_up", "warm_up_in_background"], "simulate"),
    **dict.fromkeys(["Body", "load_body", "body_from_arrays", "read_mesh", "is_watertight", "DEFAULT_BODY",
                     "MAX_EXTENT"], "body"),
    **dict.fromkeys(["Fabric", "presets", "get_fabric", "DEFAULT_FABRIC"], "fabrics"),
    **dict.fromkeys(["garment_mesh", "export_mesh", "mesh_topology", "MeshTopology", "FORMATS"], "export"),
    **dict.fromkeys(["embedded_positions"], "kernels"),
    **dict.fromkeys(["particle_tension", "tension_colors", "link_strains", "srgb8_to_linear8", "STRAIN_SCALE",
                     "COMPRESSION_SCALE", "STRETCH_STOPS", "COMPRESSION_COLOR"], "tension"),
    **dict.fromkeys(["compute_metrics"], "metrics"),
}
__all__ = sorted(_API)


def __getattr__(name: str):
    """Load a public name on first use (PEP 562)."""
    mod = _API.get(name)
    if mod is None:
        raise AttributeError(f"module 'engine' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    object.__setattr__(sys.modules[__name__], name, value)
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Engine(types.ModuleType):
    """Importing the submodule engine.assemble must not turn `engine.assemble` (the function) into it."""

    def __setattr__(self, name: str, value) -> None:
        if name in _API and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Engine
