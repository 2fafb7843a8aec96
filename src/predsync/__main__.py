"""``python -m predsync``."""

import sys

from predsync.cli import main

sys.exit(main())
