"""What the MAPF observation costs: building it for every pending routing train against one raw Flatland step."""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from sb3_flatland.observations.mapf import N_FEATURES, N_ROWS, MapfObservation
from sb3_flatland.sim.decisions import DecisionKind
from sb3_flatland.sim.simulator import Simulator


def mapf_observation_cost(level=4, seed=0, max_decisions: Optional[int] = None) -> dict:
    """Time the observation of all pending routing trains against one raw ``RailEnv.step``.

    Runs a greedy episode (answer 0 to every pending decision) of ``Simulator.from_level(level, seed)``;
    at every decision timestep with routing decisions it times :meth:`MapfObservation.build` of the
    routing trains and one ``sim.env.step(sim.auto_actions())`` on a snapshot that is then restored.

    :return: ``{"build_ms", "raw_step_ms", "ratio", "timesteps", "mean_routing_trains", "setup_ms"}``
        (means over the timed timesteps; ``setup_ms`` is the builder construction, once per map).
    """
    sim = Simulator.from_level(level, seed)
    t0 = time.perf_counter()
    obs = MapfObservation(sim)
    setup = time.perf_counter() - t0
    build_t, step_t, counts = [], [], []
    while not sim.done:
        handles = np.array([d.handle for d in sim.pending if d.kind == DecisionKind.ROUTING], dtype=np.int64)
        if handles.size:
            t0 = time.perf_counter()
            x = obs.build(handles)
            t1 = time.perf_counter()
            assert x.shape == (handles.size, N_ROWS, N_FEATURES)
            snap = sim.snapshot()
            acts = sim.auto_actions()
            t2 = time.perf_counter()
            sim.env.step(acts)
            t3 = time.perf_counter()
            sim.restore(snap)
            build_t.append(t1 - t0)
            step_t.append(t3 - t2)
            counts.append(handles.size)
            if max_decisions is not None and len(build_t) >= max_decisions:
                break
        sim.step({d.handle: 0 for d in sim.pending})
    b, s = float(np.mean(build_t)) * 1e3, float(np.mean(step_t)) * 1e3
    return {
        "build_ms": b,
        "raw_step_ms": s,
        "ratio": b / s,
        "timesteps": len(build_t),
        "mean_routing_trains": float(np.mean(counts)),
        "setup_ms": setup * 1e3,
    }
