"""The earliest conflict-free move of one train against the forecast: the planner's question, asked of every train.

The expert holds and releases trains by its space-time reservations. This asks the same question of one train at a
time, with the other trains' reservations taken from the forecast instead of a plan: every on-map train projected
along its route at its speed, unhindered, from when its malfunction ends (:mod:`sb3_flatland.sim.forecast`); the
train asking is planned last, by SIPP (:mod:`sb3_flatland.planning.sipp`) with waits where the simulator can hold it.
What comes back is how long it should wait before its next move and how much slack its arrival leaves: a timing a
student can read without the expert's plan.

Whom a train plans around: every train on the map that runs between two holds (it cannot stop before the next
one), and of the trains standing at a hold those with less slack (``T_max`` minus their unhindered arrival; ties:
the lower handle), the others only where they stand; a train waiting to depart plans around every train on the map. Two trains facing each other at
holds therefore do not both wait for the other: the one with more slack yields. Trains a controller moved in this
timestep (:meth:`ForecastWait.reserve`) count for everyone asked after them.

Per train, :meth:`ForecastWait.features` returns float32 ``[3]``: the wait until its next move in that path (in
timesteps / :data:`WAIT_NORM`, clipped to 1; 1 when no path is found), whether a path was found by T_max (1/0), and
the arrival slack ``(T_max - arrival) / T_max`` (0 when none).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from sb3_flatland.planning.paths import TimedPath
from sb3_flatland.planning.prioritised import off_map_start
from sb3_flatland.planning.problem import PlanningProblem
from sb3_flatland.planning.reservations import ReservationTable
from sb3_flatland.planning.sipp import Start

#: Timesteps of wait that read as 1.
WAIT_NORM = 32.0
#: Names of :meth:`ForecastWait.features`.
FEATURES = ("wait", "found", "arrival_slack")
#: Search budget of one query (node expansions): a query is one short SIPP search, a failed one costs no more.
MAX_EXPANSIONS = 5_000


class ForecastWait:
    """Answers, for any train of one simulator, its earliest conflict-free path around the forecast of the others.

    :param sim: the simulator (read, not changed).
    :param horizon: cells of each other train's route that are reserved.
    """

    def __init__(self, sim, horizon: int = 32) -> None:
        self.sim = sim
        self.horizon = int(horizon)
        self.problem = PlanningProblem.from_simulator(sim, wait_at_decisions_only=sim.skip_steps, shield_rule=False)
        self._key: Optional[tuple] = None
        self._res = ReservationTable()
        self._paths: dict[int, TimedPath] = {}
        self._memo: dict[int, np.ndarray] = {}
        self._slack: dict[int, int] = {}  # trains standing at a hold -> their slack; the others cannot stop
        self._reserved: set[int] = set()

    def _update(self) -> None:
        sim = self.sim
        key = (id(sim), sim.elapsed_steps, sim._pos.tobytes(), sim.malfunction_remaining().tobytes())
        if key == self._key:
            return
        self._key = key
        self._memo = {}
        now = sim.elapsed_steps
        counters = sim.malfunction_remaining().tolist()
        spc = sim.steps_per_cell.tolist()
        res = ReservationTable()
        paths: dict[int, TimedPath] = {}
        slack: dict[int, int] = {}
        holds = sim._is_decision_list
        for h in np.flatnonzero(sim._pos >= 0).tolist():
            s = int(sim._pos[h])
            states = sim.graph.follow(s, sim.tables[h], self.horizon + 1)
            start = now + counters[h]
            times = [now] + [start + i * spc[h] for i in range(1, len(states))]
            paths[h] = p = TimedPath(states, times, False)
            res.add_path(h, p)
            if holds[s]:
                slack[h] = sim.max_episode_steps - (start + (sim.distance_to_target(h) + 1) * spc[h])
        self._res, self._paths, self._slack, self._reserved = res, paths, slack, set()

    def path(self, handle: int) -> Optional[TimedPath]:
        """The train's earliest conflict-free path to its target around the others' forecast (None: none by T_max)."""
        self._update()
        sim, problem, res = self.sim, self.problem, self._res
        now = sim.elapsed_steps
        # Out of the table for this query: the train itself, and the trains at holds that yield to it.
        mine = self._slack.get(handle) if sim._pos[handle] >= 0 else None
        out = [handle] if handle in self._paths else []
        if mine is not None:
            out += [b for b, theirs in self._slack.items()
                    if b != handle and b not in self._reserved and (theirs, b) > (mine, handle)]
        removed = [(b, self._paths[b]) for b in out]
        for b, p in removed:
            res.remove(b)
            if b != handle:  # a train that yields stays where it stands
                res.add(b, p.states[0] >> 2, now)
        try:
            s = int(sim._pos[handle])
            if s >= 0:
                first = now + int(sim.malfunction_remaining()[handle]) + int(sim.steps_per_cell[handle])
                start = Start(s, now, on_map=True, first_move=first)
            else:
                start = off_map_start(problem, handle, now)
            return problem.search(handle, start, res, max_expansions=MAX_EXPANSIONS)
        finally:
            for b, p in removed:
                res.remove(b)
                res.add_path(b, p)

    def reserve(self, handle: int, path: TimedPath) -> None:
        """Hold ``path`` for ``handle`` for the rest of this timestep's queries (a controller that moves a train
        along it keeps the trains asked after it out of its way)."""
        self._update()
        self._res.remove(handle)
        self._res.add_path(handle, path)
        self._paths[handle] = path
        self._reserved.add(handle)
        self._memo = {}

    def features(self, handle: int) -> np.ndarray:
        """float32 ``[3]`` (module docstring)."""
        self._update()
        hit = self._memo.get(handle)
        if hit is not None:
            return hit
        sim = self.sim
        now = sim.elapsed_steps
        out = np.array([1.0, 0.0, 0.0], dtype=np.float32)
        p = self.path(handle)
        if p is not None:
            nxt = p.times[0] if p.from_off_map else (p.times[1] if len(p.times) > 1 else now + 1)
            out[0] = min(max(nxt - now - 1, 0) / WAIT_NORM, 1.0)
            out[1] = 1.0
            out[2] = max(sim.max_episode_steps - p.arrival, 0) / sim.max_episode_steps
        self._memo[handle] = out
        return out
