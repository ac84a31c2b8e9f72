"""fleet-sim: fleets of drones sharing one radio link for intermittent feedback.

Entry points: the ``fleet-sim`` command (:mod:`fleet_sim.cli`); in Python,
``fleet_sim.scenario.load_scenario`` and ``fleet_sim.runner.simulate``.
"""

from .cache import use_kernel_cache

use_kernel_cache()  # before any kernel is defined (fleet_sim.cache says why)

__version__ = "0.1.0"
