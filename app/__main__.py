"""``python -m app``: the same as ``gs4-app``."""

import sys

from app.cli import main

sys.exit(main())
