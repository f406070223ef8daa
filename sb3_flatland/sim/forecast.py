"""A space-time forecast: when every train on the map is projected to be on each cell of its route.

What the planner decides from and the paper's observations do not show: *who will be where, when*. Each on-map
train is projected along its current route (the simulator's planned path from where it stands: its shortest path,
or the path it replanned after a Deviate) at its own speed, starting when its malfunction is over, unhindered by the
others. That is the forecast; a query asks it, for one train and one of its options (the route through its planned
or its alternative exit, or the route it would enter the map on), about the next ``n_cells`` cells of that route:

- when the first other train is forecast to enter each cell, relative to when this train would (the *slack*:
  negative, the other is there first);
- whether that train runs the cell in the opposite direction (it would meet this one head-on) or the same one;
- whether a train stands on the cell now.

Times are in timesteps. The forecast is rebuilt lazily, once per simulator state (timestep, positions,
malfunctions), so every query of one timestep shares it; a level-4 timestep (80 trains) builds it from the cached
planned cells in one pass over the routes' first ``horizon`` cells.

Per option, :meth:`Forecast.option_features` returns float32 ``[n_cells * 3 + 3]`` (see
:data:`CELL_FEATURES` and :data:`SUMMARY_FEATURES`), normalised by ``horizon`` and clipped to ``[-1, 1]``; a cell
no other train is forecast on has slack 1. :meth:`Forecast.decision_features` stacks the two options of a
decision (the second all zeros, with ``exists`` 0, where there is no alternative).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from sb3_flatland.errors import Sb3FlatlandError
from sb3_flatland.sim.decisions import Decision, DecisionKind

#: Per cell of the option's route: slack of the first other train (its entry minus ours, / horizon, clipped to
#: [-1, 1]; 1 when none), it runs the cell against us (1/0), it stands on the cell now (1/0).
CELL_FEATURES = ("slack", "opposite", "occupied_now")
#: Per option: it exists, the first cell (/ n_cells) that a train running against us is forecast to reach no later
#: than we do (we meet it head-on before or there; 1 when none), trains forecast on the option's cells (/ 10, clipped).
SUMMARY_FEATURES = ("exists", "first_head_on", "n_trains")


class ForecastError(Sb3FlatlandError, ValueError):
    """A forecast query with a bad argument (a train or option that does not exist)."""


class Forecast:
    """The projected occupancy of the cells ahead of every on-map train of one simulator.

    :param sim: the :class:`~sb3_flatland.sim.simulator.Simulator` whose trains are forecast (read, not changed).
    :param horizon: cells of each train's route that are projected; also the normalisation of times.
    :param n_cells: cells of an option's route that a query describes.
    :raises ForecastError: for a horizon or n_cells below 1.
    """

    def __init__(self, sim, horizon: int = 32, n_cells: int = 10) -> None:
        if horizon < 1 or n_cells < 1:
            raise ForecastError(f"horizon and n_cells must be >= 1, not {horizon} and {n_cells}")
        self.sim = sim
        self.horizon = int(horizon)
        self.n_cells = int(n_cells)
        self._key: Optional[tuple] = None
        # cell -> list of (train, entry step, exit step, previous cell, next cell): the forecast of this state.
        self._by_cell: dict[int, list[tuple[int, int, int, int, int]]] = {}

    @property
    def n_features(self) -> int:
        """Features of one option."""
        return self.n_cells * len(CELL_FEATURES) + len(SUMMARY_FEATURES)

    # --------------------------------------------------------------- forecast
    def _state_key(self) -> tuple:
        sim = self.sim
        return (id(sim), sim.elapsed_steps, sim._pos.tobytes(), sim.malfunction_remaining().tobytes())

    def update(self) -> None:
        """Rebuild the forecast if the simulator's state changed since the last one."""
        key = self._state_key()
        if key == self._key:
            return
        self._key = key
        sim = self.sim
        now = sim.elapsed_steps
        pos = sim._pos
        on_map = np.flatnonzero(pos >= 0)
        by_cell: dict[int, list] = {}
        if len(on_map):
            counters = sim.malfunction_remaining()
            spc = sim.steps_per_cell
            h_max = self.horizon
            for h, cells in zip(on_map.tolist(), sim.planned_cells(on_map.tolist())):
                cells = cells[: h_max + 1].tolist()
                step = int(spc[h])
                start = now + int(counters[h])
                for i, c in enumerate(cells):
                    # Cell i is entered i moves after the train can move again (the current cell: now) and left
                    # one move later.
                    enter = now if i == 0 else start + i * step
                    leave = start + (i + 1) * step
                    prev = cells[i - 1] if i > 0 else -1
                    nxt = cells[i + 1] if i + 1 < len(cells) else -1
                    by_cell.setdefault(c, []).append((h, enter, leave, prev, nxt))
        self._by_cell = by_cell

    def occupancy(self, cell: int) -> list[tuple[int, int, int, int, int]]:
        """The forecast on one flat cell (``row * width + col``): ``(train, entry step, exit step, previous cell,
        next cell)`` per train forecast there (-1 for no previous / next cell)."""
        self.update()
        return list(self._by_cell.get(int(cell), ()))

    # ----------------------------------------------------------------- queries
    def option_cells(self, handle: int, option: int) -> tuple[list[int], int]:
        """The cells of one option's route and the step this train would enter the first of them.

        :param option: 0 the planned exit (off the map: entering at the start cell), 1 the alternative exit.
        :return: (flat cells, first entry step); no cells where the option does not exist.
        :raises ForecastError: for an unknown train or option.
        """
        sim = self.sim
        if not 0 <= handle < sim.n_trains or option not in (0, 1):
            raise ForecastError(f"no option {option!r} of train {handle!r} (trains 0-{sim.n_trains - 1}, options 0, 1)")
        s = int(sim._pos[handle])
        now = sim.elapsed_steps
        wait = int(sim.malfunction_remaining()[handle])
        if s < 0:
            if option == 1:
                return [], now
            first = int(sim.start_state[handle])
            # A dispatch now stands on the start cell in the next timestep.
            return self._route_cells(handle, first), now + 1 + wait
        t = sim.target_index[handle]
        first = int(sim.planned_next[t, s] if option == 0 else sim.alt_next[t, s])
        if first < 0:
            return [], now
        return self._route_cells(handle, first), now + wait + int(sim.steps_per_cell[handle])

    def _route_cells(self, handle: int, first: int) -> list[int]:
        path = self.sim.graph.follow(first, self.sim.tables[handle], self.n_cells)
        return [s >> 2 for s in path[: self.n_cells]]

    def option_features(self, handle: int, option: int) -> np.ndarray:
        """float32 ``[n_features]``: the forecast along one option of train ``handle`` (module docstring)."""
        self.update()
        n = self.n_cells
        out = np.zeros(self.n_features, dtype=np.float32)
        cells, t0 = self.option_cells(handle, option)
        if not cells:
            return out
        cell_part = out[: 3 * n].reshape(n, 3)
        cell_part[:, 0] = 1.0
        sim = self.sim
        step = int(sim.steps_per_cell[handle])
        now = sim.elapsed_steps
        prev_of_first = int(sim._pos[handle]) >> 2 if sim._pos[handle] >= 0 else -1
        h_norm = float(self.horizon)
        first_head_on = 1.0
        seen: set[int] = set()
        for k, c in enumerate(cells):
            records = self._by_cell.get(c)
            if not records:
                continue
            mine_in = t0 + k * step
            prev_c = cells[k - 1] if k > 0 else prev_of_first
            next_c = cells[k + 1] if k + 1 < len(cells) else -1
            best = None
            for other, enter, leave, o_prev, o_next in records:
                if other == handle:
                    continue
                seen.add(other)
                if enter <= now:
                    cell_part[k, 2] = 1.0
                if best is None or enter < best[0]:
                    best = (enter, o_prev, o_next)
                # Running this cell against us (coming from where we go, or going where we come from) and there no
                # later than we are: we meet it head-on before or on this cell if nothing changes.
                against = (o_prev >= 0 and o_prev == next_c) or (o_next >= 0 and o_next == prev_c)
                if against and enter <= mine_in and first_head_on == 1.0:
                    first_head_on = k / n
            if best is not None:
                enter, o_prev, o_next = best
                cell_part[k, 0] = np.clip((enter - mine_in) / h_norm, -1.0, 1.0)
                cell_part[k, 1] = float((o_prev >= 0 and o_prev == next_c) or (o_next >= 0 and o_next == prev_c))
        summary = out[3 * n:]
        summary[0] = 1.0
        summary[1] = first_head_on
        summary[2] = min(len(seen) / 10.0, 1.0)
        return out

    def decision_features(self, decision: Decision) -> np.ndarray:
        """float32 ``[2 * n_features]``: the decision's move options (Dispatch or Planned, then Deviate)."""
        second = (self.option_features(decision.handle, 1)
                  if decision.kind == DecisionKind.ROUTING else np.zeros(self.n_features, dtype=np.float32))
        return np.concatenate([self.option_features(decision.handle, 0), second])

    def batch(self, decisions: Sequence[Decision]) -> np.ndarray:
        """float32 ``[m, 2 * n_features]``: :meth:`decision_features` of each decision."""
        if not decisions:
            return np.zeros((0, 2 * self.n_features), dtype=np.float32)
        return np.stack([self.decision_features(d) for d in decisions])
