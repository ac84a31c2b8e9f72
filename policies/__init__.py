"""The paper's control policy for one disturbed LTI axis, computed offline and applied over arrays.

``model``         axis model and safe region, validated (the paper's assumptions)
``sets``          support functions, ``t_max``, ``S*``, ``t_off*``, margins for sampled feedback
``time_optimal``  min-max time-optimal feedback ``f_v*``, ``f_u*``, ``f_d*`` and plans (orders 2 to 4)
``link``          when the feedback link is on: ``intermittent``, ``continuous``, ``periodic``,
                  ``event_triggered``

This package knows nothing of drones, wind or radios.
"""
