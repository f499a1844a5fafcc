"""seamsim engine: sewing patterns -> square-grid particles + bonding particles -> leapfrog drape.

Pipeline (one module per stage of ../METHOD, see README):
pattern (schema, validation) -> discretize (square grid, masses, links) -> seams (bonding
particles, ties) -> model (flat arrays, built once) -> kernels (state -> state) -> tension/export.
"""

__version__ = "0.1.0"
