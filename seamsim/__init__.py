"""seamsim's command line, the top layer: `seamsim ...` or `python -m seamsim ...` (see cli.py).

The layers import downward only: seamsim (CLI) -> server (service) -> engine (the simulator).
The programming interface is the engine's (`engine.__all__`); this package only parses arguments.
"""
