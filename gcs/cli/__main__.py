"""``python3 -m gcs.cli ...`` is ``tvgf ...``."""
import sys

try:
    from gcs.cli.main import main
except KeyboardInterrupt:          # Ctrl-C while Python starts: the exit status of an interrupt, no traceback
    print("tvgf: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
