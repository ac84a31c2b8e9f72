"""``python -m fleet_sim`` is the ``fleet-sim`` command."""

import sys

from .cli import main

sys.exit(main())
