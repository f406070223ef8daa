"""Observation builders over the shared :class:`~sb3_flatland.sim.simulator.Simulator`.

- :mod:`sb3_flatland.observations.mapf`: the routing (MAPF) observation, ``[3, 53]`` per train;
- :mod:`sb3_flatland.observations.mads`: the dispatching (MADS) observation;
- :mod:`sb3_flatland.observations.monolithic`: the monolithic baseline's per-train vector;
- :mod:`sb3_flatland.observations.builders`: one interface over the views' observations.

Only the MAPF names are re-exported here; import the others from their modules.
"""

from sb3_flatland.observations.mapf import MAPF_FEATURES, MapfObservation, mapf_space

__all__ = ["MAPF_FEATURES", "MapfObservation", "mapf_space"]
