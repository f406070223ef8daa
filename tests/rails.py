"""Small hand-made Flatland rails and a builder for ``RailEnv`` instances with explicit trains.

Not a test module: the tests import it (``from tests.rails import ...`` or ``import rails``).

Cells are written from their transitions: ``cell((heading, exit), ...)`` sets, for each pair, the bit
"a train in this cell heading ``heading`` may leave through ``exit``". Directions are Flatland's:
0 north, 1 east, 2 south, 3 west. Every cell used below is checked to be a legal Flatland cell type
(a rotation of one of ``RailEnvTransitions.transition_list``).

Trains are given explicitly (:class:`Train`); :func:`build_env` feeds them to Flatland through its own
line/timetable generator hooks, so ``env.reset()`` builds the agents, their target configurations
(exploded to every valid heading at the target cell, as Flatland does for generated lines), the
distance map and ``_max_episode_steps`` exactly as for a generated level.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Optional, Sequence

import numpy as np
from flatland.core.env_observation_builder import DummyObservationBuilder
from flatland.envs.grid.rail_env_grid import RailEnvTransitions
from flatland.envs.malfunction_generators import Malfunction, NoMalfunctionGen
from flatland.envs.rail_env import RailEnv
from flatland.envs.rail_generators import rail_from_grid_transition_map
from flatland.envs.rail_grid_transition_map import RailGridTransitionMap
from flatland.envs.rail_trainrun_data_structures import Waypoint
from flatland.envs.timetable_utils import Line, Timetable

N, E, S, W = 0, 1, 2, 3
_TRANSITIONS = RailEnvTransitions()

Cell = tuple[int, int]


def cell(*moves: tuple[int, int]) -> int:
    """16-bit Flatland cell code allowing each ``(heading, exit)`` move; asserts it is a legal cell type."""
    code = 0
    for heading, exit_ in moves:
        code |= 1 << ((3 - heading) * 4 + (3 - exit_))
    assert code == 0 or _TRANSITIONS.is_valid(code), f"not a Flatland cell type: {moves} -> {code:016b}"
    return code


# Building blocks.
EMPTY = 0
HORIZONTAL = cell((E, E), (W, W))
VERTICAL = cell((N, N), (S, S))
DEAD_END_EAST = cell((E, W))  # track ends on the east side: a train heading east turns back west
DEAD_END_WEST = cell((W, E))
DEAD_END_NORTH = cell((N, S))
DEAD_END_SOUTH = cell((S, N))


@dataclass(frozen=True)
class Train:
    """One train of a hand-made scenario.

    :param start: initial cell ``(row, col)``.
    :param heading: initial heading (0 N, 1 E, 2 S, 3 W).
    :param target: target cell ``(row, col)``; every valid heading there counts as arrival.
    :param earliest_departure: first step the train may depart (it is READY from ``max(ED, 1)``).
    :param latest_arrival: scheduled latest arrival step.
    :param speed: maximum speed (1 = one cell per step).
    """

    start: Cell
    heading: int
    target: Cell
    earliest_departure: int = 0
    latest_arrival: int = 100
    speed: float = 1.0


@dataclass(frozen=True)
class Rail:
    """A hand-made rail: the transition grid plus a picture and the cells worth naming."""

    grid: np.ndarray
    picture: str
    cells: Mapping[str, Cell]

    @property
    def height(self) -> int:
        return int(self.grid.shape[0])

    @property
    def width(self) -> int:
        return int(self.grid.shape[1])


class _LineFromTrains:
    """Flatland line generator returning the given trains' start and target."""

    def __init__(self, trains: Sequence[Train]):
        self.trains = list(trains)

    def __call__(self, rail, num_agents, hints=None, num_resets=0, np_random=None) -> Line:
        assert num_agents == len(self.trains)
        waypoints = {
            i: [[Waypoint(tuple(t.start), int(t.heading))], [Waypoint(tuple(t.target), None)]]
            for i, t in enumerate(self.trains)
        }
        return Line(agent_waypoints=waypoints, agent_speeds=[t.speed for t in self.trains])


class _TimetableFromTrains:
    """Flatland timetable generator returning the given trains' departure/arrival times and T_max."""

    def __init__(self, trains: Sequence[Train], max_episode_steps: int):
        self.trains = list(trains)
        self.max_episode_steps = int(max_episode_steps)

    def __call__(self, agents, distance_map, agents_hints=None, np_random=None) -> Timetable:
        return Timetable(
            earliest_departures=[[t.earliest_departure, None] for t in self.trains],
            latest_arrivals=[[None, t.latest_arrival] for t in self.trains],
            max_episode_steps=self.max_episode_steps,
        )


class ScheduledMalfunctionGen(NoMalfunctionGen):
    """Deterministic malfunctions: ``{(step, handle): duration}``.

    Flatland calls the generator once per train, in handle order, at the start of every step, so the
    ``k``-th call is train ``k % n`` at step ``env._elapsed_steps``. As with Flatland's own generator the
    train is then out of order for ``duration`` steps (it cannot move during the step it breaks in).
    Subclasses ``NoMalfunctionGen`` so the attributes the simulator snapshots exist.
    """

    def __init__(self, schedule: Mapping[tuple[int, int], int]):
        super().__init__()
        self.schedule = dict(schedule)
        self.env: Optional[RailEnv] = None
        self._calls = 0

    def generate(self, np_random) -> Optional[Malfunction]:
        assert self.env is not None
        handle = self._calls % self.env.get_num_agents()
        self._calls += 1
        duration = self.schedule.get((int(self.env._elapsed_steps), handle), 0)
        return Malfunction(duration) if duration > 0 else None


def build_env(
    rail: Rail | np.ndarray,
    trains: Sequence[Train],
    max_episode_steps: int,
    *,
    malfunctions: Optional[Mapping[tuple[int, int], int]] = None,
    seed: int = 0,
) -> RailEnv:
    """A reset ``RailEnv`` on ``rail`` with exactly ``trains`` and T_max = ``max_episode_steps``.

    :param malfunctions: optional ``{(step, handle): duration}`` breakdowns (none by default).
    """
    grid = rail.grid if isinstance(rail, Rail) else np.asarray(rail, dtype=np.uint16)
    height, width = grid.shape
    tmap = RailGridTransitionMap(width=width, height=height, transitions=RailEnvTransitions())
    tmap.grid = np.array(grid, dtype=np.uint16)
    mgen = ScheduledMalfunctionGen(malfunctions or {}) if malfunctions else None
    env = RailEnv(
        width=width,
        height=height,
        rail_generator=rail_from_grid_transition_map(tmap),
        line_generator=_LineFromTrains(trains),
        timetable_generator=_TimetableFromTrains(trains, max_episode_steps),
        number_of_agents=len(trains),
        obs_builder_object=DummyObservationBuilder(),
        malfunction_generator=mgen,
        remove_agents_at_target=True,
        random_seed=seed,
    )
    if mgen is not None:
        mgen.env = env
    env.reset(random_seed=seed)
    for t in trains:
        assert tmap.is_valid_configuration((tuple(t.start), t.heading)), f"invalid start {t}"
    return env


def _grid(rows: Iterable[Iterable[int]]) -> np.ndarray:
    return np.array([list(r) for r in rows], dtype=np.uint16)


# ---------------------------------------------------------------------------------------------------
# (a) Passing loop on a straight line.
def passing_loop() -> Rail:
    """A straight line with a passing loop (siding) above it.

    ::

        col:  0   1   2   3   4   5   6   7
        row 0         +---+---+---+
                      |           |
        row 1 |---+---S---+---+---M---+---|

    Row 1 is the main line, dead ends at both ends. ``S`` = (1, 2): heading east a train may go
    straight (main line, 3 cells to ``M``) or turn left (north) into the siding (5 cells to ``M``).
    ``M`` = (1, 5): heading west it may go straight or turn right (north) into the siding.
    Those two are the only decision states: ((1, 2), E) and ((1, 5), W).
    """
    e = EMPTY
    h = HORIZONTAL
    switch_s = cell((E, E), (E, N), (W, W), (S, W))
    switch_m = cell((W, W), (W, N), (E, E), (S, E))
    corner_sw = cell((N, E), (W, S))  # (0, 2): from below turn east; from the east turn down
    corner_se = cell((E, S), (N, W))  # (0, 5)
    grid = _grid([
        [e, e, corner_sw, h, h, corner_se, e, e],
        [DEAD_END_WEST, h, switch_s, h, h, switch_m, h, DEAD_END_EAST],
    ])
    return Rail(grid, passing_loop.__doc__, {"S": (1, 2), "M": (1, 5)})


# ---------------------------------------------------------------------------------------------------
# (a') A diverging switch whose branch leads into a one-way trap (the target is unreachable from it).
def trap_spur() -> Rail:
    """A main line with a branch that ends in a balloon one can enter but never leave the same way.

    ::

        col:  0   1   2   3   4   5   6   7
        row 0         +---+
        row 1         R---+          (2x2 ring; R = (1, 2) joins the branch)
        row 2         |
        row 3 |---+---S---+---+---+---+---|

    ``S`` = (3, 2): heading east a train may go straight (towards the target) or turn left (north) up
    the branch. The branch enters the ring at ``R`` clockwise; clockwise trains at ``R`` always go on
    around (only the counter-clockwise direction has the exit back down), so from the branch the target
    can never be reached. Decision states: ((3, 2), E) and ((1, 2), S) (counter-clockwise on the ring).
    """
    e = EMPTY
    h = HORIZONTAL
    switch_s = cell((E, E), (E, N), (W, W), (S, W))
    ring_r = cell((N, N), (W, N), (S, S), (S, E))  # (1, 2)
    ring_nw = cell((N, E), (W, S))  # (0, 2)
    ring_ne = cell((E, S), (N, W))  # (0, 3)
    ring_se = cell((S, W), (E, N))  # (1, 3)
    grid = _grid([
        [e, e, ring_nw, ring_ne, e, e, e, e],
        [e, e, ring_r, ring_se, e, e, e, e],
        [e, e, VERTICAL, e, e, e, e, e],
        [DEAD_END_WEST, h, switch_s, h, h, h, h, DEAD_END_EAST],
    ])
    return Rail(grid, trap_spur.__doc__, {"S": (3, 2), "R": (1, 2)})


# ---------------------------------------------------------------------------------------------------
# (b) A single track.
def single_track(length: int = 10) -> Rail:
    """One straight line of ``length`` cells in row 0 with dead ends at both ends (no decisions)::

        |---+---+---+---+---+---+---+---+---|
    """
    grid = _grid([[DEAD_END_WEST] + [HORIZONTAL] * (length - 2) + [DEAD_END_EAST]])
    return Rail(grid, single_track.__doc__, {})


def two_tracks(length: int = 10) -> Rail:
    """Two separate straight lines of ``length`` cells, rows 0 and 1, each with dead ends at both ends::

        |---+---+---+---+---+---+---+---+---|
        |---+---+---+---+---+---+---+---+---|
    """
    row = [DEAD_END_WEST] + [HORIZONTAL] * (length - 2) + [DEAD_END_EAST]
    return Rail(_grid([row, row]), two_tracks.__doc__, {})


# ---------------------------------------------------------------------------------------------------
# (c) A closed ring (square of tracks).
def ring() -> Rail:
    """A 3x3 square of track around an empty centre (8 cells, no switches)::

        +---+---+
        |       |
        +   .   +
        |       |
        +---+---+

    Every cell has exactly one exit per direction of travel: clockwise trains stay clockwise.
    """
    e = EMPTY
    nw = cell((N, E), (W, S))
    ne = cell((E, S), (N, W))
    se = cell((S, W), (E, N))
    sw = cell((W, N), (S, E))
    grid = _grid([
        [nw, HORIZONTAL, ne],
        [VERTICAL, e, VERTICAL],
        [sw, HORIZONTAL, se],
    ])
    return Rail(grid, ring.__doc__, {})


# ---------------------------------------------------------------------------------------------------
# (c') A switch facing two opposing trains, one on each branch.
def fork(stem: int = 2) -> Rail:
    """A stem from the west that splits at ``F`` = (1, ``stem``) into an upper and a lower line::

        col:  0   1   2   3   4          (stem = 2)
        row 0         +---+---|
        row 1 |---+---F
        row 2         +---+---|

    Heading east at ``F`` a train may turn left (north) or right (south). Coming back west along either
    branch it merges into the stem. ``stem`` (>= 2) is the number of stem cells west of ``F``.
    """
    e = EMPTY
    h = HORIZONTAL
    fork_f = cell((E, N), (E, S), (S, W), (N, W))  # symmetric switch facing east
    up = cell((N, E), (W, S))  # (0, stem): from F going north turn east; from the east turn south
    down = cell((S, E), (W, N))  # (2, stem): from F going south turn east; from the east turn north
    pad = [e] * stem
    grid = _grid([
        pad + [up, h, DEAD_END_EAST],
        [DEAD_END_WEST] + [h] * (stem - 1) + [fork_f, e, e],
        pad + [down, h, DEAD_END_EAST],
    ])
    return Rail(grid, fork.__doc__, {"F": (1, stem)})
