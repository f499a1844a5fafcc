"""Imported last in the validation fork server (server/sandbox.py), after the heavy modules: moves
every object it has into the GC's permanent generation, so a forked child's collections do not
touch (and copy) the parent's pages. Not imported anywhere else."""

import gc

gc.collect()
gc.freeze()
