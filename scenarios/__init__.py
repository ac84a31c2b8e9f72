"""The example scenarios, shipped as the templates of ``fleet-sim init`` (see ``fleet_sim.templates``)."""
