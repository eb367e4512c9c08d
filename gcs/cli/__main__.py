"""``python3 -m gcs.cli ...`` is ``tvgf ...``."""
import sys

from gcs.cli.main import main

sys.exit(main())
