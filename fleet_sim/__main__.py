"""``python -m fleet_sim`` is the ``fleet-sim`` command."""

from .cli import entry

entry()
