"""``python -m semloc`` runs the command line."""

import sys

from semloc.cli import main

sys.exit(main())
