"""The paper's test levels and seeded construction of Flatland ``RailEnv`` instances.

The five levels are those of the paper's Table "Instance complexities" (Flatland 3 challenge
style: sparse rail generator, line length 2, malfunctions 20-50 steps). All trains run at
constant speed 1 unless a fractional speed profile is asked for.

``make_env(level, seed)`` builds the env exactly as
``flatland.env_generation.env_generator.env_generator`` does (same generators, same seeding),
but with :class:`DummyObservationBuilder` and without step recording, which cost time on every
step and which the simulator does not need.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import numbers
import os
import re
import sys
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Union

from flatland.core.env_observation_builder import DummyObservationBuilder, ObservationBuilder
from flatland.envs.line_generators import sparse_line_generator
from flatland.envs.malfunction_generators import MalfunctionParameters, ParamMalfunctionGen
from flatland.envs.rail_env import RailEnv
from flatland.envs.rail_generators import sparse_rail_generator

from sb3_flatland.errors import InvalidLevelError, InvalidSeedError, LevelFileError, UnknownNameError

#: Named speed profiles: maps of speed -> share of trains.
SPEED_PROFILES: dict[str, dict[float, float]] = {
    "constant": {1.0: 1.0},
    "fractional": {1.0: 0.25, 1.0 / 2.0: 0.25, 1.0 / 3.0: 0.25, 1.0 / 4.0: 0.25},
}


@dataclass(frozen=True)
class Level:
    """Parameters of one test level.

    :param n_trains: number of trains (agents).
    :param width: map width in cells (the paper's *x*).
    :param height: map height in cells (the paper's *y*).
    :param n_cities: number of cities the sparse generator tries to place.
    :param malfunction_interval: mean steps between malfunctions of one train (rate = 1/interval);
        0 disables malfunctions.
    :param malfunction_duration: (min, max) duration in steps; Flatland adds one step.
    :param max_rails_between_cities: rails connecting two cities.
    :param max_rail_pairs_in_city: parallel track pairs in a city.
    :param speed_profile: map speed -> share of trains, or a name from :data:`SPEED_PROFILES`.
    :param grid_mode: place cities on a grid (False: random, as in the challenge).
    :param name: label used in result files.
    """

    n_trains: int
    width: int
    height: int
    n_cities: int
    malfunction_interval: int
    malfunction_duration: tuple[int, int] = (20, 50)
    max_rails_between_cities: int = 2
    max_rail_pairs_in_city: int = 2
    speed_profile: Union[str, Mapping[float, float]] = "constant"
    grid_mode: bool = False
    name: str = "custom"
    _speeds: tuple = field(default=(), repr=False, compare=False)

    def __post_init__(self) -> None:
        for attr in ("n_trains", "width", "height", "n_cities", "max_rails_between_cities", "max_rail_pairs_in_city"):
            value = getattr(self, attr)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 1:
                raise InvalidLevelError(f"level parameter {attr}={value!r} must be a positive integer")
        if not isinstance(self.malfunction_interval, numbers.Integral) or self.malfunction_interval < 0:
            raise InvalidLevelError(f"malfunction_interval={self.malfunction_interval!r} must be an integer >= 0")
        lo, hi = self.malfunction_duration
        if not (0 <= lo <= hi):
            raise InvalidLevelError(f"malfunction_duration={self.malfunction_duration!r} must satisfy 0 <= min <= max")
        if self.width < 10 or self.height < 10:
            raise InvalidLevelError(f"map {self.width}x{self.height} is too small: Flatland's sparse generator needs >= 10x10")
        speeds = self.speeds
        total = sum(speeds.values())
        if abs(total - 1.0) > 1e-6 or any(not (0 < s <= 1) for s in speeds) or any(p < 0 for p in speeds.values()):
            raise InvalidLevelError(f"speed profile {speeds!r} needs speeds in (0, 1] and shares summing to 1")

    @property
    def speeds(self) -> dict[float, float]:
        """The speed profile as a map speed -> share."""
        if isinstance(self.speed_profile, str):
            try:
                return dict(SPEED_PROFILES[self.speed_profile])
            except KeyError:
                raise UnknownNameError(
                    f"unknown speed profile {self.speed_profile!r}; known: {', '.join(SPEED_PROFILES)}"
                ) from None
        return dict(self.speed_profile)

    def with_speed_profile(self, profile: Union[str, Mapping[float, float]]) -> "Level":
        """This level with another speed profile (e.g. ``"fractional"``), named ``NAME-PROFILE``.

        :raises UnknownNameError: for an unknown profile name.
        """
        if isinstance(profile, str) and profile not in SPEED_PROFILES:
            raise UnknownNameError(f"unknown speed profile {profile!r}; known: {', '.join(SPEED_PROFILES)}")
        suffix = profile if isinstance(profile, str) else "custom-speed"
        return dataclasses.replace(self, speed_profile=profile, name=f"{self.name}-{suffix}")


#: The paper's Table "Instance complexities".
LEVELS: dict[int, Level] = {
    0: Level(n_trains=7, width=30, height=30, n_cities=2, malfunction_interval=540, name="0"),
    1: Level(n_trains=10, width=30, height=30, n_cities=2, malfunction_interval=900, name="1"),
    2: Level(n_trains=20, width=30, height=30, n_cities=3, malfunction_interval=1800, name="2"),
    3: Level(n_trains=50, width=30, height=35, n_cities=3, malfunction_interval=4500, name="3"),
    4: Level(n_trains=80, width=35, height=30, n_cities=5, malfunction_interval=7200, name="4"),
}

#: The larger networks of the bench's shield lines and the rescheduler issue, by their train counts.
SCALE_LEVELS: dict[str, Level] = {
    "160": Level(n_trains=160, width=50, height=50, n_cities=10, malfunction_interval=7200, name="160"),
    "320": Level(n_trains=320, width=70, height=70, n_cities=20, malfunction_interval=7200, name="320"),
}

#: The endings of the env files Flatland's ``RailEnvPersister`` writes and reads (pickle, msgpack).
LEVEL_FILE_SUFFIXES = (".pkl", ".mpk")
#: A level file's record name: its path, ``#``, the first 12 hex digits of its SHA-256.
_FILE_NAME = re.compile(r"^(?P<path>.+?)(?:#(?P<digest>[0-9a-f]{6,64}))?$")
_DIGEST_LEN = 12


@dataclass(frozen=True)
class FileLevel(Level):
    """A level read from an env file saved by Flatland's ``RailEnvPersister`` (``.pkl``, ``.mpk``): one fixed episode,
    its rail, timetable, trains and malfunction generator's random state as saved, at timestep 0.

    The parameters of :class:`Level` are read from the file (``n_cities`` is 0: a file does not say how its rail was
    generated). The file holds one episode, so a seed does not change it: every seed plays the file as saved, as
    Flatland's own runner plays ``--env-path FILE`` (without ``--post-seed``). Build one with :func:`get_level`.

    :param path: the file, as given.
    :param sha256: the hex SHA-256 of the file's bytes; :func:`make_env` refuses the file if it has changed since.
    """

    path: str = ""
    sha256: str = ""

    def __post_init__(self) -> None:
        # Nothing to check: the parameters are what Flatland saved, not settings a generator must be able to build.
        pass

    def with_speed_profile(self, profile: Union[str, Mapping[float, float]]) -> "Level":
        """Refused: a file's trains run at the speeds saved in it.

        :raises InvalidLevelError: always.
        """
        raise InvalidLevelError(f"level file {self.path!r}: its trains' speeds are the file's, not a speed profile "
                                f"({profile!r})")


def is_level_file(level: object) -> bool:
    """Whether ``level`` names a level file: a path (or its record name ``PATH#DIGEST``) ending in ``.pkl`` / ``.mpk``."""
    if isinstance(level, os.PathLike):
        level = os.fspath(level)
    if not isinstance(level, str):
        return False
    m = _FILE_NAME.match(level)
    return m is not None and m["path"].lower().endswith(LEVEL_FILE_SUFFIXES)


def _load_file_env(path: str, obs_builder: ObservationBuilder | None = None) -> RailEnv:
    """The env of a level file, as saved; whatever goes wrong is a :class:`LevelFileError` naming the file."""
    from flatland.envs.persistence import RailEnvPersister

    if not Path(path).is_file():
        raise LevelFileError(f"level file {path!r} does not exist")
    try:
        env_dict = RailEnvPersister.load_env_dict(path)
        if not isinstance(env_dict, dict) or "grid" not in env_dict or "agents" not in env_dict:
            raise LevelFileError(f"level file {path!r} is not an env saved by Flatland's RailEnvPersister "
                                 f"(it holds a {type(env_dict).__name__}{'' if not isinstance(env_dict, dict) else ' without grid and agents'})")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env, _ = RailEnvPersister.load_new(path, obs_builder=obs_builder if obs_builder is not None else DummyObservationBuilder())
    except LevelFileError:
        raise
    except Exception as exc:  # noqa: BLE001 - a corrupt file fails anywhere in pickle, msgpack or Flatland
        raise LevelFileError(f"level file {path!r} cannot be read as a Flatland env: {type(exc).__name__}: {exc}") from exc
    if env.get_num_agents() < 1:
        raise LevelFileError(f"level file {path!r} has no trains")
    if env._elapsed_steps != 0:
        raise LevelFileError(f"level file {path!r} was saved at timestep {env._elapsed_steps}, not at the start of an "
                             "episode")
    return env


def _sha256(path: str) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise LevelFileError(f"level file {path!r} cannot be read: {exc}") from exc


@functools.lru_cache(maxsize=64)
def _file_level(path: str, mtime_ns: int, size: int) -> FileLevel:
    """The :class:`FileLevel` of ``path`` (cached per version of the file: levels are resolved often)."""
    digest = _sha256(path)
    env = _load_file_env(path)
    speeds = Counter(float(a.speed_counter.max_speed) for a in env.agents)
    malfunction = env.malfunction_process_data
    rate = float(getattr(malfunction, "malfunction_rate", 0.0) or 0.0)
    return FileLevel(
        n_trains=env.get_num_agents(), width=env.width, height=env.height, n_cities=0,
        malfunction_interval=round(1.0 / rate) if rate > 0 else 0,
        malfunction_duration=(int(getattr(malfunction, "min_duration", 0)), int(getattr(malfunction, "max_duration", 0))),
        speed_profile={s: c / env.get_num_agents() for s, c in speeds.items()},
        name=f"{path}#{digest[:_DIGEST_LEN]}", path=path, sha256=digest,
    )


def level_file(level: Union[str, os.PathLike]) -> FileLevel:
    """The :class:`FileLevel` of a level file's path, or of its record name ``PATH#DIGEST`` (which also checks that the
    file is still the one recorded).

    :raises LevelFileError: for a missing, unreadable or corrupt file, one that is not a Flatland env, one saved after
        timestep 0, or a file whose SHA-256 no longer starts with the recorded digest.
    """
    m = _FILE_NAME.match(os.fspath(level))
    path, digest = m["path"], m["digest"]
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise LevelFileError(f"level file {path!r} does not exist") from None
    except OSError as exc:
        raise LevelFileError(f"level file {path!r} cannot be read: {exc}") from exc
    lvl = _file_level(path, st.st_mtime_ns, st.st_size)
    if digest is not None and not lvl.sha256.startswith(digest):
        raise LevelFileError(f"level file {path!r} has changed: its SHA-256 is {lvl.sha256[:_DIGEST_LEN]}..., the "
                             f"record names {digest}")
    return lvl


LevelLike = Union[int, str, Level]


def get_level(level: LevelLike) -> Level:
    """Resolve a level id (0-4, ``"3"``, ``"level3"``), a level id with a named speed profile (``"4-fractional"``: the
    name :meth:`Level.with_speed_profile` gives, so a record's level resolves again), the path of an env file saved by
    Flatland's ``RailEnvPersister`` (``.pkl`` / ``.mpk``, or its record name ``PATH#DIGEST``: a :class:`FileLevel`),
    or pass a :class:`Level` through.

    :raises UnknownNameError: for an id that is not one of the paper's levels.
    :raises LevelFileError: for a level file that is missing, corrupt, not a Flatland env, or changed since its record.
    """
    if isinstance(level, Level):
        return level
    if is_level_file(level):
        return level_file(level)
    key = level
    if isinstance(key, str):
        base, sep, profile = key.rpartition("-")
        if sep and base and profile in SPEED_PROFILES:
            return get_level(base).with_speed_profile(profile)
        stripped = key.lower().removeprefix("level").removeprefix("test").strip("_- ")
        key = int(stripped) if stripped.isdigit() else key
    if isinstance(key, numbers.Integral) and not isinstance(key, bool) and int(key) in LEVELS:
        return LEVELS[int(key)]
    raise UnknownNameError(f"unknown level {level!r}; known levels: {', '.join(map(str, LEVELS))} or a Level(...)")


#: The validation seeds are 900, 901, ... (at most 100): disjoint from the test seeds 0-49 and from every training
#: stream (>= 1000).
VALIDATION_SEED_START, MAX_VALIDATION_SEEDS = 900, 100


def validation_seeds(n: int) -> tuple[int, ...]:
    """The first ``n`` validation seeds (900, 901, ...).

    :raises InvalidSeedError: for ``n`` outside [1, 100].
    """
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not 1 <= n <= MAX_VALIDATION_SEEDS:
        raise InvalidSeedError(f"{n!r} validation seeds: use 1 to {MAX_VALIDATION_SEEDS} "
                               f"(seeds {VALIDATION_SEED_START}-{VALIDATION_SEED_START + MAX_VALIDATION_SEEDS - 1})")
    return tuple(range(VALIDATION_SEED_START, VALIDATION_SEED_START + int(n)))


def check_seed(seed: object) -> int:
    """Return ``seed`` as an int, or raise :class:`InvalidSeedError` if it is not an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0 or seed >= 2**32:
        raise InvalidSeedError(f"seed {seed!r} must be an integer in [0, 2**32)")
    return int(seed)


def release_flatland_caches() -> None:
    """Clear the ``functools.lru_cache`` s on Flatland's env and rail methods.

    Those caches are keyed by ``self``, so each one keeps every env (or rail) it has seen alive, with
    its ~8 MB of pre-drawn malfunction numbers: a process that builds env after env (training, long
    evaluations) grows by ~10 MB per episode. Clearing them only costs recomputation.
    """
    from flatland.core.transition_map import GridTransitionMap
    from flatland.envs.rail_env import AbstractRailEnv
    from flatland.envs.rail_grid_transition_map import RailGridTransitionMap

    for cls in (AbstractRailEnv, RailEnv, GridTransitionMap, RailGridTransitionMap):
        for attr in vars(cls).values():
            if hasattr(attr, "cache_clear"):
                attr.cache_clear()


def make_env(level: LevelLike, seed: int, obs_builder: ObservationBuilder | None = None) -> RailEnv:
    """Build and reset the RailEnv of ``level`` with ``seed``.

    The same (level, seed) gives the same rail, timetable and malfunctions every time, on machines where numpy
    picks the same SIMD kernels: Flatland's timetable rounds a float mean of travel times, and numpy's AVX-512 sum
    can round it the other way (level 4 seed 992; ``NPY_DISABLE_CPU_FEATURES`` turns those kernels off).

    :param level: a level id, a :class:`Level`, or a level file (:class:`FileLevel`: its env as saved, for any seed).
    :param seed: integer >= 0, seeds rail, line, timetable and malfunction generation.
    :param obs_builder: Flatland observation builder; default :class:`DummyObservationBuilder`.
    :raises InvalidLevelError: when Flatland cannot build the level (e.g. cities do not fit).
    :raises LevelFileError: for a level file that is missing, corrupt, not a Flatland env, or changed.
    """
    lvl = get_level(level)
    seed = check_seed(seed)
    release_flatland_caches()
    if isinstance(lvl, FileLevel):
        # One episode, as saved (the seed does not change it: see FileLevel); a file changed since it was resolved is
        # another level.
        if _sha256(lvl.path) != lvl.sha256:
            raise LevelFileError(f"level file {lvl.path!r} has changed since it was read (SHA-256 was "
                                 f"{lvl.sha256[:_DIGEST_LEN]}...)")
        return _load_file_env(lvl.path, obs_builder)
    interval = lvl.malfunction_interval if lvl.malfunction_interval > 0 else sys.maxsize
    lo, hi = lvl.malfunction_duration
    env = RailEnv(
        width=lvl.width,
        height=lvl.height,
        rail_generator=sparse_rail_generator(
            max_num_cities=lvl.n_cities,
            grid_mode=lvl.grid_mode,
            max_rails_between_cities=lvl.max_rails_between_cities,
            max_rail_pairs_in_city=lvl.max_rail_pairs_in_city,
            p_level_free=0,
        ),
        malfunction_generator=ParamMalfunctionGen(
            MalfunctionParameters(min_duration=lo, max_duration=hi, malfunction_rate=1.0 / interval)
        ),
        line_generator=sparse_line_generator(speed_ratio_map=lvl.speeds, line_length=2),
        number_of_agents=lvl.n_trains,
        obs_builder_object=obs_builder if obs_builder is not None else DummyObservationBuilder(),
        record_steps=False,
        random_seed=seed,
    )
    try:
        with warnings.catch_warnings():
            # The sparse generator warns when it builds fewer cities than asked; that is part of the benchmark.
            warnings.simplefilter("ignore", UserWarning)
            env.reset(random_seed=seed)
    except (ValueError, AssertionError, IndexError) as exc:
        raise InvalidLevelError(f"Flatland cannot build level {lvl.name!r} ({lvl}) with seed {seed}: {exc}") from exc
    if env.get_num_agents() != lvl.n_trains:
        raise InvalidLevelError(
            f"level {lvl.name!r} with seed {seed}: Flatland placed {env.get_num_agents()} of {lvl.n_trains} trains "
            "(too few stations for the trains)"
        )
    return env
