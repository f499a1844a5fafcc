"""python -m bench [--quick] [--out DIR]: the same as `seamsim bench`."""

import sys

from .run import main

sys.exit(main())
