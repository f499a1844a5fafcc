"""Imported in the validation fork server (server/sandbox.py PRELOAD): compiles or loads the tie
visibility kernels once (engine.warm_visibility), so every forked child has them and no request
pays ~0.3 s (cached) or seconds (a fresh install) for them. Not imported anywhere else."""

from engine import warm_visibility

warm_visibility()
