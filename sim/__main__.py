"""``python -m sim`` = ``python -m sim.fleet``."""
import sys

from .fleet import main

sys.exit(main())
