"""seamsim engine: sewing patterns -> square-grid particles + bonding particles -> leapfrog drape.

Pipeline (one module per stage of ../METHOD, see README):
pattern (schema, validation) -> discretize (square grid, masses, links) -> seams (bonding
particles, ties) -> model (flat arrays, built once) -> kernels (state -> state) -> tension/export.
"""

__version__ = "0.1.0"


def _guard_numba_cache() -> None:
    """Drop numba's on-disk cache when any kernel source changed.

    numba keys a cached function on its own file only: run_chunk (simulate.py) inlines kernels from
    kernels.py and body.py, and a stale cached copy of it crashes after those change. One hash over
    the kernel files, stored beside the cache, decides.
    """
    import hashlib
    from pathlib import Path

    here = Path(__file__).parent
    cache = here / "__pycache__"
    h = hashlib.sha256()
    for name in ("kernels.py", "body.py", "simulate.py", "selfcontact.py"):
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
