"""``python -m jaxtrack.cli``."""

import sys

from . import main

sys.exit(main())
