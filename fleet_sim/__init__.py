"""fleet-sim: fleets of drones sharing one radio link for intermittent feedback.

Entry points: the ``fleet-sim`` command (:mod:`fleet_sim.cli`); in Python,
``fleet_sim.scenario.load_scenario`` and ``fleet_sim.runner.simulate``.
"""

__version__ = "0.1.0"
