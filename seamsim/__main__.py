"""python -m seamsim ...: the same as the `seamsim` console script."""

import sys

from .cli import main

sys.exit(main())
