"""``python -m sim`` = ``python -m sim.fleet``."""
import sys

from sim.fleet import main

sys.exit(main())
