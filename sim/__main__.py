"""``python -m quadstep.sim fig1 --out DIR``: see :mod:`quadstep.sim.cli`."""

import sys

from .cli import main

sys.exit(main())
