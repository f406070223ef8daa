"""Prioritised planning (PP) baseline: SIPP plans in priority order, MCP execution, replanning on malfunctions.

The method of the 2020 Flatland challenge winner (Li et al., ICAPS 2021, "Scalable Rail Planning and
Replanning"), built from :mod:`sb3_flatland.planning`:

- ``reset``: every train is planned at step 0 by SIPP in priority order (the chosen ordering, then random
  orderings while ``n_random_orders`` allow; the best plan is kept), then improved by ``lns_iterations``
  iterations of large-neighbourhood search. Both are bounded by counts, so a (level, seed) gets the same plan on
  any machine; ``time_budget_s`` and ``lns_time_s`` add optional wall-clock caps. A train without a
  conflict-free path arriving by T_max is cancelled: never dispatched.
- every timestep, ``flatland_actions`` executes the plan by the minimum-communication policy
  (:mod:`sb3_flatland.planning.mcp`): a train enters a cell only when the train planned to visit it before has
  left it (or leaves it in the same step) and never earlier than planned.
- when a train breaks down (``replan=True``), the trains the breakdown delays are replanned around the broken
  train's updated occupancy (:func:`~sb3_flatland.planning.replanning.replan_after_malfunction`); a train held
  when its plan moved it (someone else answered its decision) is re-timed the same way.
- when the trains leave the plan (``repair=True``) — a train off its path, one that entered a cell before the
  train planned there first had left it, a train without a plan that moved — the plan is *repaired*: the
  disturbed trains are put back into the plan that still holds for the others (:mod:`sb3_flatland.planning.repair`),
  replanning everyone from where they stand only where that delivers more trains. ``repair=False`` is the
  previous behaviour (always replan everyone), kept for comparison as ``pp_decisions_full_replan``.
- :meth:`PrioritisedPlanningController.decision_action` answers a simulator :class:`Decision` with the
  decision-level action its plan implies, so PP can serve as an expert for other controllers.

Speeds: plans use each train's steps per cell as its shortest stay in a cell; a slow train keeps moving inside
its cell and MCP gates only its cell exits. Without malfunctions the executed arrivals equal the planned ones
at speed 1 (the paper's levels) and with the ``"fractional"`` speed profile alike.
"""

from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np
from flatland.envs.rail_env_action import RailEnvActions
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.controllers.base import FlatlandController
from sb3_flatland.planning.lns import improve_lns
from sb3_flatland.planning.mcp import DeadlockError, MCPSchedule, project
from sb3_flatland.planning.orderings import check_ordering, priority_order
from sb3_flatland.planning.paths import INF_TIME, TimedPath, plan_score
from sb3_flatland.planning.prioritised import plan_with_search
from sb3_flatland.planning.problem import PlanningProblem, Rescheduling
from sb3_flatland.planning.repair import best_repair
from sb3_flatland.planning.replanning import ReplanResult, replan_after_malfunction, replan_from_state
from sb3_flatland.planning.sipp import MAX_EXPANSIONS
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.simulator import Simulator

_NOTHING = RailEnvActions.DO_NOTHING.value
_FORWARD = RailEnvActions.MOVE_FORWARD.value
_STOP = RailEnvActions.STOP_MOVING.value
_READY, _MALF_OFF, _DONE = int(TrainState.READY_TO_DEPART), int(TrainState.MALFUNCTION_OFF_MAP), int(TrainState.DONE)


class PrioritisedPlanningController(FlatlandController):
    """Prioritised planning with SIPP, MCP execution and partial replanning after malfunctions.

    :param ordering: priority ordering of the first plan, a name of
        :data:`~sb3_flatland.planning.orderings.ORDERINGS` (``"random"``: a seeded random order).
    :param n_random_orders: random orderings tried after the first one; the plan with most arrivals, then least
        total arrival time, is kept.
    :param replan: replan the trains a malfunction delays (False: MCP only absorbs the delay).
    :param time_budget_s: optional wall-clock cap in seconds on the initial planning (None: none). When it runs
        out the random-order search stops with the best complete plan; if even the first ordering is not done, the
        trains not yet planned are cancelled. A cap makes the plan depend on the machine's speed and load.
    :param lns_iterations: iterations of large-neighbourhood search (:mod:`sb3_flatland.planning.lns`) after the
        orderings, to fit cancelled trains in (0: none). Replanning is bounded per search by ``max_expansions``.
    :param lns_time_s: optional wall-clock cap in seconds on the LNS, within what is left of ``time_budget_s``
        (None: none; 0: no LNS).
    :param wait_at_decisions_only: plan on-map waits only in the simulator's decision states (its decision set),
        the only places a decision-level simulator can hold a train, and behind a train ahead (for
        :meth:`decision_action`). None: when the simulator skips steps (is driven by :meth:`Simulator.step`).
        After a breakdown such plans are re-timed by MCP projection and partially replanned like Flatland-level
        ones: MCP only holds a train where the decision set asks it, or where the cell ahead is taken.
    :param full_replan_on_malfunction: replan every train from where it stands after a breakdown instead of
        projection + partial replanning (slower, and it cancels trains the partial replanning keeps; for
        comparison).
    :param seed: seed of the random orderings.
    :param max_expansions: node expansions per SIPP search before the train counts as infeasible.
    :param repair: repair the plan when the trains leave it, and re-time trains held when the plan moved them
        (False: replan every train from where it stands, and let MCP absorb holds).
    :param shield_rule: on a shielded decision-level simulator, plan only moves the shield admits
        (:mod:`sb3_flatland.planning.shield_rule`); False: plan by the cells alone and let the repair re-time what the
        shield masks (the planner before the rescheduler issue).
    :param retry_cancelled: after each arrival, fit the trains the plan gave up before they departed again around
        the plan (:meth:`_repair`; an arrival is where room appears that a plan made from a dense state, e.g. on
        taking over mid-episode, did not have). False: a train given up stays cancelled.
    :param rescheduling: how the trains on the map are planned from a state the plan did not make (on taking over,
        in repairs; :class:`~sb3_flatland.planning.problem.Rescheduling`: leaders first, a train without a path holding
        its cell only for a while against them). None: in rank order, a train without a path holding its cell for ever.
    :raises ValueError: for an unknown ordering, a negative ``n_random_orders`` or ``lns_iterations``, or a
        non-positive budget.

    :ivar stats: counters of the current episode: planning time in seconds, orders tried, cancelled trains,
        malfunction events, replans (accepted), full replans, ``repairs`` (events), ``repaired_trains`` (trains
        replanned by them), ``repair_time_s``, ``repair_cancelled`` (trains with a plan before a repair and none
        after it, parked trains included), ``repair_full_replans`` (repairs that kept the full replan instead) and
        ``retimings`` (re-timings of held trains), ``retries`` (tries of ``retry_cancelled``).
    """

    name = "pp"

    def __init__(
        self,
        ordering: str = "longest_first",
        n_random_orders: int = 0,
        replan: bool = True,
        time_budget_s: Optional[float] = None,
        seed: int = 0,
        max_expansions: int = MAX_EXPANSIONS,
        lns_time_s: Optional[float] = None,
        lns_iterations: int = 50,
        wait_at_decisions_only: Optional[bool] = None,
        full_replan_on_malfunction: bool = False,
        repair: bool = True,
        shield_rule: bool = False,
        retry_cancelled: bool = False,
        rescheduling: Optional[Rescheduling] = None,
    ) -> None:
        self.ordering = check_ordering(ordering)
        if n_random_orders < 0:
            raise ValueError(f"n_random_orders={n_random_orders!r} must be >= 0")
        if time_budget_s is not None and not time_budget_s > 0:
            raise ValueError(f"time_budget_s={time_budget_s!r} must be > 0 (or None: no cap)")
        if lns_time_s is not None and not lns_time_s >= 0:
            raise ValueError(f"lns_time_s={lns_time_s!r} must be >= 0 (or None: no cap)")
        if lns_iterations < 0:
            raise ValueError(f"lns_iterations={lns_iterations!r} must be >= 0")
        self.lns_time_s = None if lns_time_s is None else float(lns_time_s)
        self.lns_iterations = int(lns_iterations)
        self.wait_at_decisions_only = wait_at_decisions_only
        self.full_replan_on_malfunction = bool(full_replan_on_malfunction)
        self.repair = bool(repair)
        self.shield_rule = bool(shield_rule)
        self.retry_cancelled = bool(retry_cancelled)
        self.rescheduling = rescheduling
        self.decision_level = False  # resolved per episode in reset()
        self.n_random_orders = int(n_random_orders)
        self.replan = bool(replan)
        self.time_budget_s = None if time_budget_s is None else float(time_budget_s)
        self.seed = int(seed)
        self.max_expansions = int(max_expansions)
        self._sim: Optional[Simulator] = None
        self.problem: Optional[PlanningProblem] = None
        self.schedule: Optional[MCPSchedule] = None
        self.stats: dict[str, float] = {}

    def __repr__(self) -> str:
        return (f"PrioritisedPlanningController(ordering={self.ordering!r}, n_random_orders={self.n_random_orders}, "
                f"replan={self.replan}, lns_iterations={self.lns_iterations}, time_budget_s={self.time_budget_s}, "
                f"lns_time_s={self.lns_time_s}, repair={self.repair}"
                + (", retry_cancelled=True" if self.retry_cancelled else "")
                + (f", rescheduling={self.rescheduling!r}" if self.rescheduling is not None else "") + ")")

    # ------------------------------------------------------------------ episode
    def reset(self, sim: Simulator) -> None:
        """Plan every train of ``sim`` (from step 0, or from the current state when attached mid-episode)."""
        self._sim = sim
        self.decision_level = sim.skip_steps if self.wait_at_decisions_only is None else bool(self.wait_at_decisions_only)
        self.problem = PlanningProblem.from_simulator(sim, wait_at_decisions_only=self.decision_level,
                                                      shield_rule=self.shield_rule, rescheduling=self.rescheduling)
        n = sim.n_trains
        self.parked: dict[int, int] = {}  # on-map trains without a path -> the cell they hold forever
        self.stats = {"planning_time_s": 0.0, "orders_tried": 0, "budget_exceeded": 0, "malfunction_events": 0,
                      "replans": 0, "replans_accepted": 0, "replan_time_s": 0.0, "full_replans": 0,
                      "repairs": 0, "repaired_trains": 0, "repair_time_s": 0.0, "repair_cancelled": 0,
                      "repair_full_replans": 0, "retimings": 0}
        self._cache_key: Optional[tuple] = None
        self._actions: dict[int, int] = {}
        self._moves_to: dict[int, int] = {}
        self._counters = sim.malfunction_remaining()
        self._last_now = sim.elapsed_steps
        self._arrived_at_retry = int((sim.train_states == _DONE).sum())
        now = sim.elapsed_steps
        t_start = time.perf_counter()
        if (sim.positions < 0).all() and (sim.train_states != _DONE).all():
            # Nobody has departed yet (step 0, or the first decision of a step-skipping simulator).
            budget = INF_TIME if self.time_budget_s is None else self.time_budget_s
            result = plan_with_search(self.problem, self.ordering, self.n_random_orders, self.seed,
                                      budget, self.max_expansions, now=now)
            self.rank = np.empty(n, dtype=np.int64)
            self.rank[result.order] = np.arange(n)
            paths = result.paths
            lns_time = min(INF_TIME if self.lns_time_s is None else self.lns_time_s, budget - result.planning_time_s)
            if self.lns_iterations > 0 and lns_time > 0 and not result.budget_exceeded:
                paths, iterations, accepted = improve_lns(
                    self.problem, paths, None if lns_time >= INF_TIME else lns_time, self.seed,
                    max_iterations=self.lns_iterations, max_expansions=self.max_expansions, now=now)
                self.stats.update(lns_iterations=iterations, lns_accepted=accepted)
            self.stats.update(planning_time_s=time.perf_counter() - t_start, orders_tried=result.orders_tried,
                              budget_exceeded=int(result.budget_exceeded))
            self._install(paths)
        else:
            # Attached mid-episode: plan everyone from where they stand, in the ordering's priority.
            self.rank = np.empty(n, dtype=np.int64)
            self.rank[priority_order(self.ordering, self.problem, rng=np.random.default_rng(self.seed))] = np.arange(n)
            t0 = time.perf_counter()
            self._full_replan(sim)
            self.stats["planning_time_s"] = time.perf_counter() - t0
        self.stats["cancelled"] = sum(1 for p in self.schedule.paths if p is None)

    @property
    def paths(self) -> list[Optional[TimedPath]]:
        """The current plan: per train its path from its current state (None: arrived, cancelled or parked)."""
        return list(self.schedule.paths) if self.schedule is not None else []

    def moving(self, sim: Simulator) -> set[int]:
        """The trains the plan moves at this timestep (given up ones too: under the shield they follow their
        shortest path). The shield's :attr:`~sb3_flatland.sim.shield.Shield.intent_source` while this plan routes
        the trains."""
        self.flatland_actions(sim)
        return set(self._moves_to) | set(self.parked)

    def intended_route(self, handle: int, state: int) -> Optional[tuple[list[int], int]]:
        """Train ``handle``'s planned states and the index of ``state`` among them, from its progress on (None: its plan
        does not pass there). The shield's :attr:`~sb3_flatland.sim.shield.Shield.route_source` while this plan
        routes the trains."""
        sched = self.schedule
        p = sched.paths[handle] if sched is not None else None
        if p is None:
            return None
        try:
            return p.states, p.states.index(state, max(sched.progress[handle], 0))
        except ValueError:
            return None

    def _install(self, paths: list[Optional[TimedPath]]) -> None:
        # Every path starts where its train stands now: index 0 on the map, -1 (not entered yet) off it.
        progress = [0 if (p is not None and not p.from_off_map) else -1 for p in paths]
        self.schedule = MCPSchedule(paths, progress)

    def _free_at(self, sim: Simulator, counters: np.ndarray) -> list[int]:
        """Earliest timestep each train can stand in its next cell (off the map: on its start cell).

        A train with ``r`` malfunction steps left moves again in the step from ``now + r``; at speed 1 it is in
        the next cell one step later, at a fractional speed after the steps it still needs to cross its cell.
        """
        now = sim.elapsed_steps
        exit_steps = self._steps_to_exit(sim)
        return [now + int(c) + exit_steps[h] for h, c in enumerate(counters.tolist())]

    def _steps_to_exit(self, sim: Simulator) -> list[int]:
        """Move steps each train needs to leave its cell (1 at speed 1 and off the map)."""
        out = [1] * sim.n_trains
        for h in np.flatnonzero(self.problem.steps_per_cell > 1).tolist():
            sc = sim.env.agents[h].speed_counter
            if sim.env.agents[h].current_configuration is not None:
                out[h] = max(1, math.ceil((1 - float(sc.distance)) / float(sc.max_speed) - 1e-9))
        return out

    def _replan_everyone(self, sim: Simulator, free_at: list[int]) -> ReplanResult:
        """Every train not arrived planned from where it stands (:func:`~sb3_flatland.planning.replanning.replan_from_state`)."""
        active = [t != _DONE for t in sim.train_states.tolist()]
        return replan_from_state(self.problem, sim.positions.tolist(), active, free_at, self.rank.tolist(),
                                 sim.elapsed_steps, self.max_expansions)

    def _full_replan(self, sim: Simulator) -> None:
        result = self._replan_everyone(sim, self._free_at(sim, sim.malfunction_remaining()))
        self.parked = {h: int(sim.positions[h]) >> 2 for h in result.parked}
        self._install(result.paths)
        self.stats["full_replans"] = self.stats.get("full_replans", 0) + 1

    # ---------------------------------------------------------------- per step
    def flatland_actions(self, sim: Simulator) -> dict[int, int]:
        """Flatland actions of the current timestep by MCP over the current plan (replanning first if needed)."""
        if sim is not self._sim or self.schedule is None:
            self.reset(sim)
        key = (sim.elapsed_steps, sim.positions.tobytes(), sim.train_states.tobytes(), sim.malfunction_remaining().tobytes())
        if key == self._cache_key:
            return dict(self._actions)
        self._sync(sim)
        self._actions = self._mcp_actions(sim)
        self._cache_key = key
        return dict(self._actions)

    def _sync(self, sim: Simulator) -> None:
        """Advance each train's progress to where it stands; repair the plan where the trains left it, replan after breakdowns."""
        now = sim.elapsed_steps
        pos = sim.positions.tolist()
        tst = sim.train_states.tolist()
        counters = sim.malfunction_remaining()
        sched = self.schedule
        lost = now < self._last_now  # restored to an earlier state (e.g. by a tree search)
        disturbed: set[int] = set()
        entered: list[tuple[int, int]] = []
        for h in range(sim.n_trains):
            if lost:
                break
            p = sched.paths[h]
            k = sched.progress[h]
            if p is None:
                if tst[h] != _DONE and pos[h] >= 0 and self.parked.get(h) != pos[h] >> 2:
                    disturbed.add(h)  # a train without a plan moved (someone else dispatched or moved it)
                continue
            if k >= len(p):
                continue
            if tst[h] == _DONE:
                entered.extend((h, i) for i in range(k + 1, len(p)))
                sched.progress[h] = len(p)
            elif pos[h] < 0:
                lost = k >= 0
            elif k < 0 or p.states[k] != pos[h]:
                try:
                    j = p.states.index(pos[h], k + 1)
                except ValueError:
                    disturbed.add(h)  # not on its path any more (a deviation)
                    continue
                entered.extend((h, i) for i in range(k + 1, j + 1))
                sched.progress[h] = j
        # MCP order check: a visit may only have started after the one before it in its cell ended.
        for h, i in entered:
            before = sched.prev[h][i]
            if before is not None and not sched.visit_complete(*before):
                disturbed.add(h)
        self._last_now = now
        new_broken = [h for h in range(sim.n_trains)
                      if counters[h] > 0 and self._counters[h] == 0 and not sched.done(h)]
        self._counters = counters
        self.stats["malfunction_events"] += len(new_broken)
        if lost or (disturbed and not self.repair):
            self._full_replan(sim)
            return
        if disturbed:
            free_at = self._free_at(sim, counters)
            self._repair(sim, disturbed | self._overdue(free_at) if self.replan else disturbed, free_at)
            return
        if new_broken and self.replan:
            if self.full_replan_on_malfunction:
                self._full_replan(sim)
                return
            self._replan_after_malfunction(sim, new_broken, counters)
        if self.repair and self.replan:
            # Trains late for their plan (held when it moved them): re-time them like a breakdown, before the
            # trains ordered behind them wait for them.
            overdue = self._overdue(self._free_at(sim, counters))
            if overdue:
                self._replan_after_malfunction(sim, sorted(overdue), counters)
                self.stats["retimings"] += 1
        if self.retry_cancelled and self.replan:
            self._retry(sim, tst, pos, counters)

    def _retry(self, sim: Simulator, tst: list[int], pos: list[int], counters: np.ndarray) -> None:
        """Trains the plan gave up before they departed, fitted again around the plan once a train has arrived since
        the last try (an arrival is when room appears that the plan did not have)."""
        arrived = sum(t == _DONE for t in tst)
        if arrived == self._arrived_at_retry:
            return
        waiting = {h for h, p in enumerate(self.schedule.paths) if p is None and tst[h] != _DONE and pos[h] < 0}
        if not waiting:
            return
        self._arrived_at_retry = arrived
        self._repair(sim, waiting, self._free_at(sim, counters))
        self.stats["retries"] = self.stats.get("retries", 0) + 1

    def _overdue(self, free_at: list[int]) -> set[int]:
        """Trains that cannot make their next planned move in time: held when the plan moved them, or broken down.

        :param free_at: earliest timestep each train can stand in its next cell (:meth:`_free_at`).

        A train ahead of its plan needs nothing: MCP holds it where it can, and where it cannot, it only matters
        once it enters a cell out of order, which the order check catches.
        """
        sched = self.schedule
        return {h for h, p in enumerate(sched.paths)
                if p is not None and not sched.done(h) and p.times[sched.progress[h] + 1] < free_at[h]}

    def _repair(self, sim: Simulator, disturbed: set[int], free_at: list[int]) -> None:
        """Put the disturbed trains back into the plan that still holds for the others.

        The others are re-timed by MCP projection without the disturbed trains (which also re-times the late ones),
        the disturbed trains (and the parked ones, which may have room again) are replanned around them
        (:func:`~sb3_flatland.planning.repair.best_repair`), and the trains that end up later than planned get the
        partial replanning of a breakdown (:func:`~sb3_flatland.planning.replanning.replan_after_malfunction`).
        If a train is still left without a path, replanning everyone is kept instead where it delivers more.

        :param free_at: earliest timestep each train can stand in its next cell (:meth:`_free_at`).
        """
        t0 = time.perf_counter()
        now = sim.elapsed_steps
        sched = self.schedule
        # Deadlocked trains hold their cells forever; the other parked trains may have room again.
        stuck = {int(h) for h in np.flatnonzero(sim.deadlock_step >= 0)}
        group = (set(disturbed) | set(self.parked)) - stuck
        planned = [p.arrival if p is not None and not sched.done(h) else None for h, p in enumerate(sched.paths)]
        rest = MCPSchedule([None if h in group else p for h, p in enumerate(sched.paths)], sched.progress)
        try:
            kept = project(rest, now, free_at, self.problem.steps_per_cell.tolist())
        except DeadlockError:
            self._full_replan(sim)
            return
        current = sim.positions.tolist()
        for h in stuck:
            kept[h] = None
        result = best_repair(self.problem, kept, group, current, free_at, self.rank.tolist(), now,
                             [(h, current[h] >> 2) for h in stuck if current[h] >= 0], self.max_expansions)
        parked = [(h, current[h] >> 2) for h in sorted(set(result.parked) | stuck) if current[h] >= 0]
        on_map = [c >= 0 for c in current]
        polished = replan_after_malfunction(self.problem, result.paths, planned, on_map, [], free_at,
                                            self.rank.tolist(), now, parked, self.max_expansions)
        paths = polished.paths
        st = self.stats
        if set(result.parked) - stuck:
            # A train the repair could not fit: replanning everyone from where they stand may fit it.
            full = self._replan_everyone(sim, free_at)
            if plan_score(full.paths, self.problem.deadline) < plan_score(paths, self.problem.deadline):
                paths, parked = full.paths, [(h, current[h] >> 2) for h in full.parked]
                st["repair_full_replans"] += 1
        self.parked = dict(parked)
        self._install(paths)
        st["repairs"] += 1
        st["repaired_trains"] += len(result.affected)
        st["repair_time_s"] += time.perf_counter() - t0
        st["repair_cancelled"] += sum(1 for h, p in enumerate(paths) if p is None and planned[h] is not None)

    def _replan_after_malfunction(self, sim: Simulator, broken: list[int], counters: np.ndarray) -> None:
        now = sim.elapsed_steps
        sched = self.schedule
        free_at = self._free_at(sim, counters)
        projected = project(sched, now, free_at, self.problem.steps_per_cell.tolist())
        planned = [p.arrival if p is not None and not sched.done(h) else None for h, p in enumerate(sched.paths)]
        on_map = (sim.positions >= 0).tolist()
        result = replan_after_malfunction(self.problem, projected, planned, on_map, broken, free_at, self.rank.tolist(),
                                          now, list(self.parked.items()), self.max_expansions)
        self.stats["replans"] += 1
        self.stats["replans_accepted"] += int(result.accepted)
        self.stats["replan_time_s"] += result.planning_time_s
        self._install(result.paths)

    def _mcp_actions(self, sim: Simulator) -> dict[int, int]:
        now = sim.elapsed_steps
        pos = sim.positions.tolist()
        tst = sim.train_states.tolist()
        counters = sim.malfunction_remaining().tolist()
        ed = sim.earliest_departure.tolist()
        sched = self.schedule

        def can_move(h: int) -> bool:
            if counters[h] > 0:
                return False
            if pos[h] >= 0:
                return True
            return tst[h] == _READY or (tst[h] == _MALF_OFF and now >= ed[h])

        movers = sched.moving(now, can_move)
        self._moves_to = {h: sched.next_state(h) for h in movers}
        # A slow train inside its cell (not at the cell's exit this step) keeps moving towards the exit: it does
        # not enter the next cell in this step, so MCP has nothing to check; it stops at the exit if it must wait.
        crossing = {h for h, n in enumerate(self._steps_to_exit(sim)) if n > 1 and counters[h] == 0 and pos[h] >= 0}
        exit_action = self.problem.graph.exit_action
        actions: dict[int, int] = {}
        for h in range(sim.n_trains):
            if tst[h] == _DONE:
                continue
            nxt = self._moves_to.get(h)
            if h in crossing:
                nxt = sched.next_state(h)
            if pos[h] >= 0:
                actions[h] = _STOP if nxt is None else int(exit_action[pos[h], nxt % 4])
            else:
                # Off the map DO_NOTHING waits; STOP_MOVING would put a train recovering from a breakdown on the map.
                actions[h] = _NOTHING if nxt is None else _FORWARD
        return actions

    # ------------------------------------------------------------------ expert
    def decision_action(self, sim: Simulator, decision: Decision) -> int:
        """The decision-level action consistent with the plan for one pending decision of ``sim``.

        Dispatch decisions: DISPATCH if MCP enters the train now, else WAIT. Routing decisions: STOP if the plan
        holds the train this step; PLANNED if its next planned state is the simulator's shortest-path successor;
        DEVIATE if it is the alternative (STOP if it is neither, which Flatland's two-way switches never give).

        The controller follows ``sim`` by itself (planning on first use, replanning from the current state when
        the trains leave the plan), so it can be asked at any decision of a simulator driven by another
        controller. A decision-level simulator holds trains only in its decision states: with
        ``wait_at_decisions_only`` (the default for step-skipping simulators) the plans stop trains only there
        (and queue them behind trains ahead), which makes them executable by decisions alone. With the
        ``"signals"`` decision set that costs almost nothing against Flatland-level control; with the paper's
        ``"decision_points"`` a train can only be held on a switch, and far fewer trains fit in.
        """
        return decision.or_hold(self.planned_action(sim, decision))

    def planned_action(self, sim: Simulator, decision: Decision) -> int:
        """The plan's answer to one pending decision, whatever its mask (:meth:`decision_action` holds the train
        where the mask forbids it: a move the shield masked)."""
        self.flatland_actions(sim)
        h = decision.handle
        nxt = self._moves_to.get(h)
        if h in self.parked and sim.shield is not None:
            # The plan gave this train up where it stands; under the shield it can follow its shortest path safely.
            return int(RoutingAction.PLANNED)
        if decision.kind == DecisionKind.DISPATCH:
            return int(DispatchAction.DISPATCH) if nxt is not None else int(DispatchAction.WAIT)
        if nxt is None:
            return int(RoutingAction.STOP)
        planned, alt = sim.next_states(h)
        if nxt == planned:
            return int(RoutingAction.PLANNED)
        if nxt == alt:
            return int(RoutingAction.DEVIATE)
        return int(RoutingAction.STOP)
