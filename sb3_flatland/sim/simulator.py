"""The shared multi-agent simulator: one Flatland ``RailEnv`` seen as a stream of train decisions.

Every consumer (the Gymnasium views, the evaluator, planners and baselines) drives this one object,
so every metric is computed by the same code.

Each timestep the simulator lists the *pending decisions* (:attr:`Simulator.pending`):

- **dispatch** for off-map trains that are ready to depart and can still reach their target before
  the episode ends (``now + 1 + travel time <= T_max``); trains that cannot are never asked and stay
  cancelled;
- **routing** for on-map trains in a state of the simulator's *decision set* that can move this timestep
  (not broken down, not deadlocked): by default the decision points (more than one exit) and holding
  decisions in the last two cells before every junction (:mod:`sb3_flatland.sim.decision_sets`). A train held by *Stop* stays where
  it is and is asked again.

:meth:`Simulator.step` takes one action per pending train, translates it to Flatland actions, gives
every other train its automatic action (follow the planned path; wait off the map), steps the env,
and keeps stepping while no decision is pending (step-skipping).

Routes: a train's planned path is the shortest path from where it is to its target (ties broken
straight, left, right). *Deviate* takes the best other exit; the shortest path from the new state is
the replanned route. Routes are therefore fully described by per-target distance tables
(:class:`~sb3_flatland.sim.rail_graph.DistanceTable`), cached per map.
"""

from __future__ import annotations

import copy
import math
from array import array
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

import numpy as np
from flatland.core.effects_generator import find_effects_generator
from flatland.envs.malfunction_effects_generators import MalfunctionEffectsGenerator
from flatland.envs.rail_env import RailEnv
from flatland.envs.rail_env_action import RailEnvActions
from flatland.envs.rewards import BaseDefaultRewards, DefaultRewards
from flatland.envs.step_utils.states import TrainState

from sb3_flatland.errors import EpisodeFinishedError, InvalidActionError
from sb3_flatland.levels import LevelLike, make_env
from sb3_flatland.sim.deadlocks import deadlocked_among
from sb3_flatland.sim.decision_sets import decision_states
from sb3_flatland.sim.decisions import Decision, DecisionKind, DispatchAction, RoutingAction
from sb3_flatland.sim.metrics import EpisodeMetrics, compute_metrics
from sb3_flatland.sim.rail_graph import RailGraph
from sb3_flatland.sim.options import DEFAULT_OPTIONS, SimOptions
from sb3_flatland.sim.shield import Shield

_WAITING, _READY, _MALF_OFF, _MOVING, _STOPPED, _MALF, _DONE = (int(s) for s in TrainState)
_ON_MAP = (_MOVING, _STOPPED, _MALF)
_FORWARD = RailEnvActions.MOVE_FORWARD.value
_STOP = RailEnvActions.STOP_MOVING.value
#: The masks a pending decision can have, by its *code*: 0 dispatch, 1 routing without Deviate (Planned, Stop), 2 routing
#: with it; under the shield (:mod:`sb3_flatland.sim.shield`) also 3 dispatch with Wait only, 4 routing with Stop only,
#: 5 routing with Deviate and Stop (Planned masked). Shared, read-only.
_MASKS = tuple(
    np.array(m, dtype=bool)
    for m in ([1, 1], [1, 0, 1], [1, 1, 1], [0, 1], [0, 0, 1], [0, 1, 1])
)
for _m in _MASKS:
    _m.flags.writeable = False
_DISPATCH_CODES = (0, 3)
_MOVE_CODES = (0, 1, 2, 5)  # codes whose mask allows a move
_HOLD_CODES = (3, 4)  # codes whose mask allows none (only under the shield)

#: int8 ``[7, 3]``: what each answer (column) to a decision of each code (rows; the last row: a train not pending) is:
#: 0 not allowed (the masks above), 1 allowed with the automatic Flatland action (Wait sends nothing to an off-map
#: train, Planned follows the plan), 2 allowed with one of its own (Dispatch; Deviate, Stop).
_ANSWER = np.zeros((len(_MASKS) + 1, 3), dtype=np.int8)
for _code, _m in enumerate(_MASKS):
    _own = (2, 1) if _code in _DISPATCH_CODES else (1, 2, 2)
    _ANSWER[_code, : len(_m)] = np.where(_m, _own, 0)


def _base_codes(entries: list[tuple[int, bool, bool]]) -> list[int]:
    """The unshielded code of each pending decision ``(handle, dispatch?, has Deviate?)``: 0, or 1 + has Deviate."""
    return [0 if is_dispatch else 1 + alt for _, is_dispatch, alt in entries]


@dataclass(frozen=True)
class SimSnapshot:
    """Dynamic state of a :class:`Simulator` (the static rail and caches are shared, not copied).

    ``reward_logs`` is None when no train has intermediate stops: Flatland's per-cell reward logs
    then never affect a reward (see :class:`Simulator`).
    """

    agents: tuple
    rng_state: tuple
    elapsed_steps: int
    dones: dict
    rewards_dict: dict
    agent_positions: np.ndarray
    malfunction_gen: Optional[tuple]
    reward_logs: Any
    tracking: tuple


class Simulator:
    """Decision-level simulator over one reset ``RailEnv``.

    :param env: a freshly reset ``RailEnv`` (e.g. from :func:`sb3_flatland.levels.make_env`).
    :param skip_steps: simulate timesteps with no pending decision without returning (default True).
    :param graph: a :class:`RailGraph` of this env's rail to reuse; built if omitted.
    :param options: the simulator's options (:class:`~sb3_flatland.sim.options.SimOptions`): where on-map trains
        are asked (the decision set, default ``"signals"``) and whether the shield masks moves onto track an
        oncoming train will use before the mover can be held again (:mod:`sb3_flatland.sim.shield`; Stop and Wait
        are never masked).
    :raises TypeError: for options that are not a :class:`SimOptions`.

    :ivar options: the options.
    :ivar shield: the :class:`~sb3_flatland.sim.shield.Shield`, or None when the simulator runs unshielded.
    :ivar is_decision_state: bool ``[n_states]``, the states of the decision set (read-only).
    """

    def __init__(
        self, env: RailEnv, *, skip_steps: bool = True, graph: RailGraph | None = None,
        options: SimOptions = DEFAULT_OPTIONS,
    ) -> None:
        if not isinstance(options, SimOptions):
            raise TypeError(f"options must be a SimOptions, not {type(options).__name__}")
        self.options = options
        self.env = env
        self.skip_steps = skip_steps
        self.graph = graph if graph is not None else RailGraph(env.rail)
        g = self.graph
        self.is_decision_state = decision_states(g, options.decision_set)
        agents = env.agents
        n = len(agents)
        self.n_trains = n
        self.max_episode_steps = int(env._max_episode_steps)

        keys = [g.target_key(a.targets) for a in agents]
        unique = list(dict.fromkeys(keys))
        tables = g.tables(unique)
        #: int64 ``[n]``: row of each train's target in the stacked tables below.
        self.target_index = np.array([unique.index(k) for k in keys], dtype=np.int64)
        #: int32 ``[n_targets, n_states]`` cells to target; int64 planned / alternative successor state.
        self.dist = np.stack([t.dist for t in tables])
        self.planned_next = np.stack([t.planned_next for t in tables])
        self.alt_next = np.stack([t.alt_next for t in tables])
        self.tables = [tables[i] for i in self.target_index]
        self._planned_cells: dict[int, np.ndarray] = {}  # target row * n_states + state -> cells (planned_cells)
        self.start_state = np.array([g.state_id(a.initial_configuration) for a in agents], dtype=np.int64)
        self.earliest_departure = np.array([a.earliest_departure for a in agents], dtype=np.int64)
        self.latest_arrival = np.array([a.latest_arrival for a in agents], dtype=np.int64)
        #: int64 ``[n]``: timesteps a train needs per cell (1 at speed 1, 4 at speed 1/4).
        self.steps_per_cell = np.array([math.ceil(1.0 / float(a.speed_counter.max_speed) - 1e-9) for a in agents], dtype=np.int64)
        start_dist = self.dist[self.target_index, self.start_state].astype(np.int64)
        #: int64 ``[n]``: timesteps from a dispatch action to arrival without any waiting.
        self.min_travel_time = np.where(start_dist < np.iinfo(np.int32).max, 1 + start_dist * self.steps_per_cell, np.iinfo(np.int64).max // 2)
        # What _sync reads per train and per state in its loop, as Python lists, or as array.arrays (their items read as
        # Python ints) for the per-map tables [n_targets * n_states], where a train's row starts at its offset:
        # whether a state has an alternative exit towards the target, and the Flatland action that follows the planned
        # path (static per map).
        self._offset_list = (self.target_index * g.n_states).tolist()
        self._has_alt = array("b", (self.alt_next >= 0).astype(np.int8).tobytes())
        states = np.arange(g.n_states)
        auto_action = np.where(
            self.planned_next >= 0, g.exit_action[states[None, :], np.maximum(self.planned_next, 0) % 4], _FORWARD
        )
        self._auto_table = array("b", auto_action.astype(np.int8).tobytes())
        self._auto: dict[int, int] = {}  # this timestep's automatic actions of the trains on the map
        self._earliest_list = self.earliest_departure.tolist()
        self._start_list = self.start_state.tolist()
        self._last_dispatch_list = (self.max_episode_steps - self.min_travel_time).tolist()  # the last step to arrive
        self._is_decision_list = self.is_decision_state.tolist()

        # Flatland's default rewards log every train's arrivals, departures and states per cell, but read
        # the logs only to score intermediate stops. Without intermediate stops (line length 2, as in all
        # the paper's levels) the logs never change a reward, so snapshots skip them and restore clears
        # them (keeping memory flat over millions of MCTS steps); with stops they are copied exactly.
        self._reward_logs_matter = any(len(a.waypoints) > 2 for a in agents) or _reward_proxy(env.rewards) is None
        mf = find_effects_generator(env.effects_generator, MalfunctionEffectsGenerator)
        self._malfunction_gen = mf.malfunction_generator if mf is not None else None

        # Dynamic tracking (all of it is in snapshots).
        self._pos = np.full(n, -1, dtype=np.int64)  # current state id, -1 off map / arrived
        self._tstate = np.zeros(n, dtype=np.int64)  # TrainState value
        self._in_malf = np.zeros(n, dtype=bool)
        self._unit_speed = (self.steps_per_cell == 1).tolist()
        #: (numerator, denominator) of each train's maximum speed, a Fraction in Flatland.
        self._max_speed = [(a.speed_counter._max_speed.numerator, a.speed_counter._max_speed.denominator) for a in agents]
        self._cell_exit = self.steps_per_cell == 1  # constant True for speed-1 trains
        self._departure_step = np.full(n, -1, dtype=np.int64)
        self._deadlock_step = np.full(n, -1, dtype=np.int64)
        #: The deadlocked trains (a frozenset, replaced as it grows, so that snapshots share it).
        self._deadlocked: frozenset[int] = frozenset()
        # (waits, known, answer) of the last deadlocked_among call, a pure function of the two: memoised once.
        self._deadlock_memo: tuple[Optional[dict], Optional[frozenset], set[int]] = (None, None, set())
        self._next_cells: dict[int, list[int]] = {}  # state -> the cells behind its exits (static, filled as met)
        self.total_reward = 0.0
        self.n_decisions = 0
        self.n_timesteps_skipped = 0
        self._pending: list[Decision] = []
        #: int64 ``[n]``: each train's row of _ANSWER while it is pending (0 dispatch, 1 routing without Deviate,
        #: 2 routing with it), -1 (its last row) while not: what _translate checks a set of answers against in one pass.
        self._pending_code = np.full(n, -1, dtype=np.int64)
        # Decisions are immutable and there are six per train (one per mask of _MASKS): built once, asked again and again.
        #: Per code of _MASKS, the decision of each train with that mask.
        self._decisions = tuple(
            [Decision(h, DecisionKind.DISPATCH if code in _DISPATCH_CODES else DecisionKind.ROUTING, m) for h in range(n)]
            for code, m in enumerate(_MASKS)
        )
        self.n_shield_holds = 0
        self._asked: tuple = ([], [], set())  # the shield's question of the pending decisions (entries, states, declined)
        self.shield = Shield(self) if options.shield else None
        self._done = False
        self._sync()
        if self.skip_steps:
            self._settle()

    # ----------------------------------------------------------- construction
    @classmethod
    def from_level(cls, level: LevelLike, seed: int, **kwargs) -> "Simulator":
        """Build the env of ``(level, seed)`` and wrap it."""
        return cls(make_env(level, seed), **kwargs)

    # ------------------------------------------------------------- properties
    @property
    def decision_set(self) -> str:
        """The decision set's name (of :attr:`options`)."""
        return self.options.decision_set

    @property
    def elapsed_steps(self) -> int:
        """Timesteps simulated so far."""
        return int(self.env._elapsed_steps)

    @property
    def done(self) -> bool:
        """True once every train has arrived or T_max is reached."""
        return self._done

    @property
    def pending(self) -> list[Decision]:
        """Decisions to answer before the next timestep, in train order."""
        return list(self._pending)

    @property
    def positions(self) -> np.ndarray:
        """int64 ``[n]``: current state id of each train, -1 when off the map."""
        return self._pos.copy()

    @property
    def train_states(self) -> np.ndarray:
        """int64 ``[n]``: Flatland ``TrainState`` value of each train."""
        return self._tstate.copy()

    @property
    def deadlock_step(self) -> np.ndarray:
        """int64 ``[n]``: timestep at which each train became deadlocked, -1 if it is not."""
        return self._deadlock_step.copy()

    @property
    def departure_step(self) -> np.ndarray:
        """int64 ``[n]``: timestep at which each train first stood on the map, -1 if never."""
        return self._departure_step.copy()

    @property
    def in_malfunction(self) -> np.ndarray:
        """bool ``[n]``: the train is broken down (cannot move next timestep)."""
        return self._in_malf.copy()

    def malfunction_remaining(self) -> np.ndarray:
        """int64 ``[n]``: timesteps until each train's current malfunction is over (0 if none)."""
        return np.array([a.malfunction_handler._malfunction_down_counter for a in self.env.agents], dtype=np.int64)

    @property
    def speeds(self) -> np.ndarray:
        """float64 ``[n]``: maximum speed of each train in cells per timestep."""
        return 1.0 / self.steps_per_cell

    def remaining_steps(self) -> int:
        return self.max_episode_steps - self.elapsed_steps

    def dispatch_feasible(self, handle: int) -> bool:
        """Whether a train dispatched now could still arrive by T_max (ignoring other trains)."""
        return self.elapsed_steps + int(self.min_travel_time[handle]) <= self.max_episode_steps

    def distance_to_target(self, handle: int) -> int:
        """Cells from the train's current (or start) state to its target along its planned path."""
        s = self._pos[handle] if self._pos[handle] >= 0 else self.start_state[handle]
        return int(self.dist[self.target_index[handle], s])

    def planned_path(self, handle: int, max_len: int | None = None) -> list[int]:
        """State ids of the train's planned path from its current (or start) state to its target."""
        s = self._pos[handle] if self._pos[handle] >= 0 else self.start_state[handle]
        return self.graph.follow(int(s), self.tables[handle], max_len)

    def planned_cells(self, handles: Sequence[int]) -> list[np.ndarray]:
        """The flat cells of :meth:`planned_path` of each train in ``handles``: int64 arrays, read-only, cached per
        (target, state) because the reservations of every on-map train are built from them at every timestep."""
        hs = np.asarray(handles, dtype=np.int64)
        pos = self._pos[hs]
        n_states = self.graph.n_states
        keys = (self.target_index[hs] * n_states + np.where(pos >= 0, pos, self.start_state[hs])).tolist()
        cache = self._planned_cells
        out = []
        for h, key in zip(hs.tolist(), keys):
            cells = cache.get(key)
            if cells is None:
                cells = np.asarray(self.graph.follow(key % n_states, self.tables[h]), dtype=np.int64) // 4
                cells.flags.writeable = False
                cache[key] = cells
            out.append(cells)
        return out

    def next_states(self, handle: int) -> tuple[int, int]:
        """(planned, alternative) successor state of an on-map train; -1 where none."""
        s = int(self._pos[handle])
        if s < 0:
            return -1, -1
        t = self.target_index[handle]
        return int(self.planned_next[t, s]), int(self.alt_next[t, s])

    # ------------------------------------------------------------------- step
    def step(self, actions: Mapping[int, int]) -> float:
        """Answer every pending decision and advance to the next timestep with a pending decision.

        :param actions: ``{handle: action}`` with one entry per pending decision; the action is a
            :class:`DispatchAction` or :class:`RoutingAction` value according to the decision's kind.
        :return: the global reward (sum over trains of Flatland's rewards) accrued by the timesteps simulated.
        :raises EpisodeFinishedError: if the episode is over.
        :raises InvalidActionError: for a missing or extra answer, an out-of-range or a masked action.
        """
        self._check_not_done()
        flat = self._translate(actions)
        if self.shield is not None:  # the decisions answered that the shield left with no move: the trains hold
            self.n_shield_holds += int(np.isin(self._pending_code, _HOLD_CODES).sum())
        reward = self._advance(flat)
        if self.skip_steps:
            reward += self._settle()
        return reward

    def step_raw(self, action_dict: Mapping[int, int]) -> float:
        """Advance one timestep with Flatland actions for any trains (for Flatland-level baselines).

        Decisions are not asked; deadlocks and metrics are tracked as for :meth:`step`.

        :param action_dict: ``{handle: RailEnvActions value}``; missing trains get DO_NOTHING.
        :return: the global reward of this timestep.
        """
        self._check_not_done()
        for h, a in action_dict.items():
            value = a.value if isinstance(a, RailEnvActions) else a
            if not (0 <= int(h) < self.n_trains) or int(value) not in range(5):
                raise InvalidActionError(f"train {h}: Flatland action {a!r} is not one of 0-4, or the train does not exist")
        return self._advance(action_dict)

    def auto_actions(self) -> dict[int, int]:
        """Flatland actions the simulator gives trains nobody is asked about: follow the planned path on the map."""
        return dict(self._auto)

    def _check_not_done(self) -> None:
        if self._done:
            raise EpisodeFinishedError(
                f"the episode ended at step {self.elapsed_steps} (T_max={self.max_episode_steps}); build a new Simulator"
            )

    def _translate(self, actions: Mapping[int, int]) -> dict[int, int]:
        # Controllers answer with plain ints (in any order): checked in one pass; anything else (numpy or enum values,
        # a bad answer) goes the long way, which names what is wrong.
        handles, values = list(actions), list(actions.values())
        if len(handles) == len(self._pending) and set(map(type, handles + values)) <= {int}:
            if not handles:
                return self.auto_actions()
            # As many distinct trains as pending, every one of them pending (a train not pending reads row -1, all
            # 0): exactly the pending trains.
            if min(handles) >= 0 and max(handles) < self.n_trains and min(values) >= 0 and max(values) <= 2:
                code = self._pending_code[handles]
                answer = _ANSWER[code, values]
                if answer.all():
                    flat = self.auto_actions()
                    for i in np.flatnonzero(answer == 2).tolist():
                        flat[handles[i]] = self._flatland_action(handles[i], int(code[i]), values[i])
                    self.n_decisions += len(values)
                    return flat
        pending = {d.handle: d for d in self._pending}
        extra = sorted(set(map(int, actions)) - set(pending))
        missing = sorted(set(pending) - set(map(int, actions)))
        if extra or missing:
            raise InvalidActionError(
                f"actions must answer exactly the pending trains {sorted(pending)}; "
                f"missing {missing}, not pending {extra}"
            )
        flat = self.auto_actions()
        dispatch = DecisionKind.DISPATCH
        for h, a in actions.items():
            d = pending[int(h)]
            mask = d.mask
            n_act = len(mask)  # N_ACTIONS of its kind
            if type(a) is int:
                ai = a
            else:
                try:
                    ai = int(a)
                except (TypeError, ValueError):
                    raise InvalidActionError(f"train {h}: action {a!r} is not an integer") from None
            if ai != a or not (0 <= ai < n_act):
                raise InvalidActionError(f"train {h}: {d.kind.name.lower()} action {a!r} is outside 0..{n_act - 1}")
            if not mask[ai]:
                raise InvalidActionError(
                    f"train {h}: {d.kind.name.lower()} action {ai} is masked; mask={mask.astype(int).tolist()}"
                )
            code = 0 if d.kind is dispatch else 2  # the unmasked rows: the mask was checked above
            if _ANSWER[code, ai] == 2:
                flat[d.handle] = self._flatland_action(d.handle, code, ai)
        self.n_decisions += len(actions)
        return flat

    def _flatland_action(self, handle: int, code: int, action: int) -> int:
        """The Flatland action of an answer that is not the automatic one (2 in _ANSWER)."""
        if code in _DISPATCH_CODES:
            return _FORWARD
        if action == RoutingAction.STOP:
            return _STOP
        s = int(self._pos[handle])  # DEVIATE
        nxt = int(self.alt_next[self.target_index[handle], s])
        return int(self.graph.exit_action[s, nxt % 4])

    def _advance(self, action_dict: Mapping[int, int]) -> float:
        _, rewards, dones, _ = self.env.step(action_dict)
        reward = float(sum(rewards.values()))
        self.total_reward += reward
        self._sync()
        return reward

    def _settle(self) -> float:
        """Step without asking anyone while no decision is pending."""
        reward = 0.0
        while not self._done and not self._pending:
            reward += self._advance(self.auto_actions())
            self.n_timesteps_skipped += 1
        return reward

    # ------------------------------------------------------------------- sync
    def _sync(self) -> None:
        """Read the trains' state after a timestep; update departures, deadlocks and pending decisions.

        One pass in plain Python over Flatland's agents, which also finds the trains that may be asked, then
        whole-array updates: at these sizes (80 trains) each numpy call costs more than its share of the loop.
        """
        width = self.graph.width
        elapsed = self.elapsed_steps
        unit_speed, max_speed, cell_exit = self._unit_speed, self._max_speed, self._cell_exit
        is_decision, earliest, last_dispatch = self._is_decision_list, self._earliest_list, self._last_dispatch_list
        auto_table, offset = self._auto_table, self._offset_list
        state_ids, tstate, malf = [], [], []
        occupant: dict[int, int] = {}  # cell -> train, in handle order
        auto: dict[int, int] = {}  # the automatic Flatland action of every train on the map
        asked: list[tuple[int, bool]] = []  # (handle, dispatch?) in handle order; routing ones until found deadlocked
        for h, a in enumerate(self.env.agents):
            cfg = a.current_configuration
            st = a.state_machine._state
            down = a.malfunction_handler._malfunction_down_counter
            tstate.append(st)
            malf.append(down)
            ready = st == _READY or (st == _MALF_OFF and down <= 0 and elapsed >= earliest[h])
            at_exit = True  # at speed 1 every step ends at a cell exit
            if not unit_speed[h]:
                # Flatland's SpeedCounter.is_cell_exit(max_speed), distance + max_speed >= 1, in integers:
                # its cache hashes Fractions, which costs more than the comparison.
                dist = a.speed_counter._distance
                p, q = max_speed[h]
                at_exit = cell_exit[h] = dist.numerator * q + p * dist.denominator >= dist.denominator * q
            if cfg is None:
                state_ids.append(-1)
            else:
                (r, c), d = cfg
                s = (r * width + c) * 4 + d
                state_ids.append(s)
                occupant[s >> 2] = h
                auto[h] = auto_table[offset[h] + s]
                if not ready and down <= 0 and at_exit and is_decision[s]:
                    asked.append((h, False))
            if ready and elapsed <= last_dispatch[h]:
                asked.append((h, True))
        if self.shield is not None:
            # Trains allowed a move at the previous decision that still stand where they were asked declined it.
            before, last = self._pos.tolist(), self._pending_code.tolist()
        self._pos[:] = state_ids
        self._tstate[:] = tstate
        self._in_malf[:] = np.asarray(malf) > 0
        new = (self._pos >= 0) & (self._departure_step < 0)
        self._departure_step[new] = elapsed
        self._done = bool(self.env.dones["__all__"])
        self._auto = auto

        # Checked every timestep: a train that has just moved can already be stuck (two trains meeting
        # head-on are deadlocked at the step they become adjacent, before either fails to move).
        self._update_deadlocks(state_ids, occupant, elapsed)

        pending: list[Decision] = []
        code = np.full(self.n_trains, -1, dtype=np.int64)
        if not self._done and asked:
            dead, has_alt = self._deadlocked, self._has_alt
            # (handle, dispatch?, has Deviate?) of every decision asked, in handle order
            entries = [(h, True, False) if is_dispatch else (h, False, bool(has_alt[offset[h] + state_ids[h]]))
                       for h, is_dispatch in asked if is_dispatch or h not in dead]
            codes = _base_codes(entries)
            if self.shield is not None and entries:
                declined = {h for h, _, _ in entries if last[h] in _MOVE_CODES and before[h] == state_ids[h]}
                self._asked = (entries, state_ids, declined)
                codes = self._shielded_codes(codes, *self._asked)
            decisions = self._decisions
            pending = [decisions[c][e[0]] for e, c in zip(entries, codes)]
            code[[e[0] for e in entries]] = codes
        self._pending_code = code
        self._pending = pending

    def _shielded_codes(self, codes: list[int], entries: list, state_ids: list[int], declined: set[int]) -> list[int]:
        """The codes of the pending decisions ``entries`` with the moves the shield masks taken out."""
        out = list(codes)
        for i, (move, deviate) in enumerate(self.shield.allowed(state_ids, entries, declined)):
            c = out[i]
            if c == 0 and not move:
                out[i] = 3
            elif c == 1 and not move:
                out[i] = 4
            elif c == 2 and not (move and deviate):
                out[i] = 1 if move else (5 if deviate else 4)
        return out

    def refresh_masks(self) -> None:
        """Ask the shield again about the pending decisions, after something it reads changed (a controller's
        :attr:`~sb3_flatland.sim.shield.Shield.route_source` set on reset). Nothing happens without a shield."""
        if self.shield is None or not self._pending:
            return
        entries, state_ids, declined = self._asked
        codes = self._shielded_codes(_base_codes(entries), entries, state_ids, declined)
        self._pending = [self._decisions[c][e[0]] for e, c in zip(entries, codes)]
        code = self._pending_code.copy()  # a snapshot may share the array
        code[[e[0] for e in entries]] = codes
        self._pending_code = code

    def _update_deadlocks(self, pos: list[int], occupant: dict[int, int], elapsed: int) -> None:
        """Find the trains newly deadlocked at this timestep, from ``pos`` (each train's state id, -1 off the map) and
        ``occupant`` (the train in each occupied cell, in handle order).

        In plain Python over the few dozen trains on the map: at these sizes each numpy call costs more than the
        loop it replaces.
        """
        if not occupant:
            return
        known = self._deadlocked
        next_cells = self._next_cells
        # Deadlocked trains stay deadlocked: only the others are examined (same answer, see find_deadlocked),
        # and of those only the ones with every next cell held (the others cannot be deadlocked).
        waits: dict[int, list[int]] = {}
        held = occupant.get
        for h in occupant.values():
            if h in known:
                continue
            s = pos[h]
            cells = next_cells.get(s)
            if cells is None:
                cells = next_cells[s] = [t >> 2 for t in self.graph.successor[s].tolist() if t >= 0]
            if cells:
                holders = list(map(held, cells))
                if None not in holders:
                    waits[h] = holders
        # A first pass of deadlocked_among's elimination: a train waiting on one that is neither waiting nor
        # deadlocked can move (usually most of them: trains queued behind a moving one).
        stuck = (known | waits.keys()).__contains__
        waits = {h: hs for h, hs in waits.items() if all(map(stuck, hs))}
        if not waits:
            return
        # The same waits as at the last check give the same answer (often: queues standing at a signal).
        memo_waits, memo_known, dead = self._deadlock_memo
        if waits != memo_waits or known != memo_known:
            dead = deadlocked_among(waits, known)
            self._deadlock_memo = (waits, known, dead)
        if dead:
            self._deadlock_step[list(dead)] = elapsed
            self._deadlocked = known | dead

    # ---------------------------------------------------------------- metrics
    def metrics(self) -> EpisodeMetrics:
        """Metrics of the episode so far (final once :attr:`done`)."""
        agents = self.env.agents
        arrival = np.array([a.arrival_time if a.arrival_time is not None else -1 for a in agents], dtype=np.int64)
        return compute_metrics(
            arrival_time=arrival,
            latest_arrival=self.latest_arrival,
            deadlocked=self._deadlock_step >= 0,
            departed=self._departure_step >= 0,
            max_episode_steps=self.max_episode_steps,
            elapsed_steps=self.elapsed_steps,
            total_reward=self.total_reward,
            n_decisions=self.n_decisions,
            n_malfunctions=sum(a.malfunction_handler.num_malfunctions for a in agents),
            n_shield_holds=self.n_shield_holds,
        )

    # ------------------------------------------------------- snapshot/restore
    def snapshot(self) -> SimSnapshot:
        """Capture the dynamic state (trains, RNG, step counter, reward logs, tracking)."""
        env = self.env
        agents = tuple(
            (
                a.current_configuration, a.old_configuration, a.target_configuration, a.moving, a.arrival_time,
                a.state_machine._state, a.state_machine.previous_state, a.state_machine.next_state,
                a.speed_counter._speed, a.speed_counter._distance, a.speed_counter._is_cell_entry,
                a.malfunction_handler._malfunction_down_counter, a.malfunction_handler.num_malfunctions,
                a.action_saver.saved_action,
            )
            for a in env.agents
        )
        mg = self._malfunction_gen
        malf = None if mg is None else (mg._cached_rand, mg._cached_broken, mg._rand_idx, mg._cached_random_state)
        tracking = (
            self._pos.copy(), self._tstate.copy(), self._in_malf.copy(), self._cell_exit.copy(),
            self._departure_step.copy(), self._deadlock_step.copy(), self._deadlocked, self._auto,
            self.total_reward, self.n_decisions, self.n_timesteps_skipped, self._pending, self._pending_code,
            self._done, self.n_shield_holds, self._asked,
        )
        return SimSnapshot(
            agents=agents,
            rng_state=env.np_random.get_state(),
            elapsed_steps=env._elapsed_steps,
            dones=dict(env.dones),
            rewards_dict=dict(env.rewards_dict),
            agent_positions=env.agent_positions.copy(),
            malfunction_gen=malf,
            reward_logs=_copy_reward_logs(env.rewards) if self._reward_logs_matter else None,
            tracking=tracking,
        )

    def restore(self, snap: SimSnapshot) -> None:
        """Return to a state captured by :meth:`snapshot` of this simulator; stepping on is bit-identical."""
        env = self.env
        for a, s in zip(env.agents, snap.agents):
            (a.current_configuration, a.old_configuration, a.target_configuration, a.moving, a.arrival_time,
             sm_state, sm_prev, sm_next, sp, dist, entry, mdc, nmf, saved) = s
            sm = a.state_machine
            sm._state, sm.previous_state, sm.next_state = sm_state, sm_prev, sm_next
            sc = a.speed_counter
            sc._speed, sc._distance, sc._is_cell_entry = sp, dist, entry
            mh = a.malfunction_handler
            mh._malfunction_down_counter, mh.num_malfunctions = mdc, nmf
            a.action_saver.saved_action = saved
        env.np_random.set_state(snap.rng_state)
        env._elapsed_steps = snap.elapsed_steps
        env.dones = dict(snap.dones)
        env.rewards_dict = dict(snap.rewards_dict)
        env.agent_positions[...] = snap.agent_positions
        if snap.malfunction_gen is not None:
            mg = self._malfunction_gen
            mg._cached_rand, mg._cached_broken, mg._rand_idx, mg._cached_random_state = snap.malfunction_gen
        if snap.reward_logs is not None:
            _restore_reward_logs(env, snap.reward_logs)
        else:
            proxy = _reward_proxy(env.rewards)
            proxy.arrivals.clear()
            proxy.departures.clear()
            proxy.states.clear()
        (pos, tstate, in_malf, cell_exit, dep, dead, self._deadlocked, self._auto, self.total_reward, self.n_decisions,
         self.n_timesteps_skipped, self._pending, self._pending_code, self._done, self.n_shield_holds,
         self._asked) = snap.tracking
        self._pos[...] = pos
        self._tstate[...] = tstate
        self._in_malf[...] = in_malf
        self._cell_exit[...] = cell_exit
        self._departure_step[...] = dep
        self._deadlock_step[...] = dead


def _reward_proxy(rewards) -> Optional[BaseDefaultRewards]:
    if isinstance(rewards, DefaultRewards) and isinstance(getattr(rewards, "_proxy", None), BaseDefaultRewards):
        return rewards._proxy
    if isinstance(rewards, BaseDefaultRewards):
        return rewards
    return None


def _copy_reward_logs(rewards) -> Any:
    """Copy the per-train arrival/departure/state logs Flatland's default rewards keep (only what can change)."""
    proxy = _reward_proxy(rewards)
    if proxy is None:
        return ("deepcopy", copy.deepcopy(rewards))
    return (
        "default",
        {h: {k: list(v) for k, v in d.items()} for h, d in proxy.arrivals.items()},
        {h: {k: list(v) for k, v in d.items()} for h, d in proxy.departures.items()},
        {h: {k: set(v) for k, v in d.items()} for h, d in proxy.states.items()},
    )


def _restore_reward_logs(env: RailEnv, logs: Any) -> None:
    if logs[0] == "deepcopy":
        env.rewards = copy.deepcopy(logs[1])
        return
    proxy = _reward_proxy(env.rewards)
    _, arrivals, departures, states = logs
    proxy.arrivals = _as_nested_defaultdict(arrivals, list)
    proxy.departures = _as_nested_defaultdict(departures, list)
    proxy.states = _as_nested_defaultdict(states, set)


def _as_nested_defaultdict(logs: dict, inner) -> defaultdict:
    out: defaultdict = defaultdict(lambda: defaultdict(inner))
    for h, d in logs.items():
        dd = defaultdict(inner)
        for k, v in d.items():
            dd[k] = inner(v)
        out[h] = dd
    return out
