"""Run controllers over levels x seeds and write one record per episode.

Records are appended to a CSV as each episode finishes, so an interrupted run loses nothing and a
rerun skips the (controller, level, seed) triples already in the file. Each record carries the git
revision of the code that produced it. Every controller, baseline or
learned, is scored by the same :meth:`Simulator.metrics`.

A *take-over* (:func:`takeover_episodes`, :func:`evaluate_takeovers`) is an episode that one controller starts and
another finishes: FIRST answers the decisions until a fraction of the episode's T_max, then each THEN controller is
reset on the live simulator, in the state FIRST left (restored from one snapshot for every THEN), and plays to the
end. Its record is named ``FIRST>PCT%>THEN`` (:func:`takeover_spec`; ``greedy>10%>pp_decisions@shield`` with the options),
and :func:`evaluate_episode` replays such a name like any other.
"""

from __future__ import annotations

import csv
import math
import os
import re
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional, Sequence, Union

from sb3_flatland.controllers import Controller, FlatlandController
from sb3_flatland.controllers.flatland_policy import OBSERVATION_BUILDER, ControllerPolicy, run_flatland_episode
from sb3_flatland.registry import make_controller
from sb3_flatland.errors import ResultsFileError, TakeoverError
from sb3_flatland.levels import LevelLike, check_seed, get_level, make_env
from sb3_flatland.parallel import check_backend, init_worker, run_tasks
from sb3_flatland.reporting import git_revision
from sb3_flatland.sim.metrics import EpisodeMetrics
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator, SimSnapshot

ControllerSpec = Union[str, Controller, Callable[[], Controller]]

#: CSV columns: the episode key, then the metrics, then timing.
RECORD_FIELDS = ["controller", "level", "seed"] + EpisodeMetrics.field_names() + ["wall_time_s", "git_rev"]


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluated episode: its key, metrics and wall time in seconds."""

    controller: str
    level: str
    seed: int
    metrics: EpisodeMetrics
    wall_time_s: float

    def row(self, git_rev: str = "") -> dict:
        return {
            "controller": self.controller, "level": self.level, "seed": self.seed, **self.metrics.as_dict(),
            "wall_time_s": round(self.wall_time_s, 4), "git_rev": git_rev,
        }


def controller_name(spec: ControllerSpec, options: Optional[SimOptions] = None) -> str:
    """The ``controller`` column of a record: the spec, with the simulator's options appended when they are not the
    defaults (``NAME@SET``, ``NAME@shield``, ``NAME@SET,shield``; :class:`~sb3_flatland.sim.options.SimOptions`)."""
    if isinstance(spec, str):
        name = spec
    elif isinstance(spec, Controller):
        name = spec.name
    else:
        name = getattr(spec, "__name__", "controller")
    return SimOptions.of(options).name(name)


def split_controller_name(name: str) -> tuple[str, SimOptions]:
    """``(spec, simulator options)`` of a record's ``controller`` column (the inverse of :func:`controller_name`)."""
    return SimOptions.split(name)


def _build(spec: ControllerSpec) -> Controller:
    if isinstance(spec, str):
        return make_controller(spec)
    if isinstance(spec, Controller):
        return spec
    return spec()


def run_episode(controller: Controller, sim: Simulator, on_step: Callable[[Simulator], None] | None = None) -> EpisodeMetrics:
    """Play one episode of ``sim`` with ``controller`` and return its metrics.

    :param on_step: called after every simulated step (e.g. to render a frame).
    """
    controller.reset(sim)
    if isinstance(controller, FlatlandController):
        while not sim.done:
            sim.step_raw(controller.flatland_actions(sim))
            if on_step is not None:
                on_step(sim)
    else:
        play_out(controller, sim, on_step)
    return sim.metrics()


def play_out(controller: Controller, sim: Simulator, on_step: Callable[[Simulator], None] | None = None,
             until: Optional[int] = None) -> None:
    """Answer ``sim``'s decisions with the decision-level ``controller`` from where it stands to the episode's end
    (no reset: also for playing on from the middle of an episode).

    :param on_step: called after every simulated step.
    :param until: stop at the first timestep at or after this one that the simulator stands at (None: the end). A
        step-skipping simulator stops only where a decision is pending, so it may stand past ``until``: the
        timesteps skipped in between ask no one, and nobody could have answered them otherwise.
    """
    while not sim.done and (until is None or sim.elapsed_steps < until):
        pending = sim.pending
        sim.step(controller.act(sim, pending) if pending else {})
        if on_step is not None:
            on_step(sim)


def make_simulator(
    controller: Controller, level: LevelLike, seed: int, skip_steps: bool | None = None,
    options: Optional[SimOptions] = None,
) -> Simulator:
    """The simulator for one episode; Flatland-level controllers see every timestep (and no shield: it masks
    decisions, which they do not answer)."""
    if skip_steps is None:
        skip_steps = not isinstance(controller, FlatlandController)
    return Simulator(make_env(level, seed), skip_steps=skip_steps, options=SimOptions.of(options))


def check_shield_applies(controller: Controller, options: Optional[SimOptions], name: str) -> None:
    """Refuse the shield for a Flatland-level controller: it answers Flatland actions, no decisions to mask.

    :param name: how the controller is named in the message.
    :raises ValueError: for options with the shield and a Flatland-level controller.
    """
    if SimOptions.of(options).shield and isinstance(controller, FlatlandController):
        raise ValueError(f"{name} acts on Flatland actions, not decisions: the shield cannot guard it")


def evaluate_episode(spec: ControllerSpec, level: LevelLike, seed: int,
                     options: Optional[SimOptions] = None, trajectories: Path | str | None = None) -> EpisodeRecord:
    """Build the controller and the (level, seed) env, play the episode, return its record.

    :param spec: a controller spec, or a take-over's (``FIRST>PCT%>THEN``, :func:`takeover_spec`).
    :param trajectories: also write the episode as a Flatland ``Trajectory`` in ``TRAJECTORIES/EP_ID/`` (EP_ID:
        :func:`episode_id`), played by Flatland's own ``PolicyRunner`` through the adapter
        (:class:`~sb3_flatland.controllers.flatland_policy.ControllerPolicy`); the record is the same.
    :raises ValueError: for the shield with a Flatland-level controller (it answers no decisions to mask).
    :raises TakeoverError: for a take-over with ``trajectories`` (two controllers in one episode: not written yet).
    """
    takeover_parts = split_takeover_spec(spec) if isinstance(spec, str) else None
    if takeover_parts is not None:  # a take-over's record replays as a take-over with that one THEN
        if trajectories is not None:
            raise TakeoverError(f"{spec!r}: a take-over's episode cannot be written as a Flatland trajectory yet")
        first, fraction, then = takeover_parts
        return takeover_episodes(first, fraction, [then], level, seed, options)[0]
    controller = _build(spec)
    lvl = get_level(level)
    name = controller_name(spec, options)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_shield_applies(controller, options, controller.name)
        if trajectories is None:
            sim = make_simulator(controller, lvl, seed, options=options)
            metrics = run_episode(controller, sim)
        else:
            metrics = _flatland_episode(controller, lvl, seed, options, Path(trajectories), episode_id(name, lvl.name, seed))
    return EpisodeRecord(name, lvl.name, int(seed), metrics, time.perf_counter() - start)


def episode_id(controller: str, level: str, seed: int) -> str:
    """The Flatland episode id (and folder name) of a record's episode: ``CONTROLLER_LLEVEL_sSEED`` with every
    character but letters, digits and ``.+@=-`` made ``_`` (a model path's slashes, a search's brackets)."""
    return re.sub(r"[^A-Za-z0-9.+@=-]", "_", f"{controller}_L{level}_s{int(seed)}")


def _flatland_episode(controller: Controller, level, seed: int, options: Optional[SimOptions], folder: Path,
                      ep_id: str) -> EpisodeMetrics:
    """Play one episode with Flatland's ``PolicyRunner`` through the adapter and write its trajectory to
    ``folder/ep_id/`` (replaced if there: a record missing from the CSV means the episode did not finish)."""
    data_dir = folder / ep_id
    if data_dir.exists():
        shutil.rmtree(data_dir)
    policy = ControllerPolicy(controller, options)
    run_flatland_episode(policy, make_env(level, seed, obs_builder=OBSERVATION_BUILDER()), data_dir, ep_id)
    return policy.metrics()


class SpecPolicy(ControllerPolicy):
    """The adapter for a controller spec named in the environment, for Flatland's command line, which builds its
    ``--policy`` class without arguments: ``SB3_FLATLAND_CONTROLLER`` (the spec, default ``greedy``),
    ``SB3_FLATLAND_SHIELD`` (``1`` for the shield) and ``SB3_FLATLAND_DECISION_SET`` (default ``signals``).

    :raises UnknownNameError: for an unknown spec or decision set.
    """

    def __init__(self) -> None:
        spec = os.environ.get("SB3_FLATLAND_CONTROLLER", "greedy")
        options = SimOptions(decision_set=os.environ.get("SB3_FLATLAND_DECISION_SET", SimOptions().decision_set),
                             shield=os.environ.get("SB3_FLATLAND_SHIELD", "0") not in ("", "0"))
        make_controller(spec)  # an unknown spec fails here, not at the first timestep
        super().__init__(lambda: make_controller(spec), options, name=controller_name(spec, options))


def _evaluate_task(task: tuple) -> EpisodeRecord:
    return evaluate_episode(*task)


def read_records(path: Path) -> list[dict]:
    """Rows of a records CSV (empty if the file does not exist); numbers parsed."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            if k in ("controller", "level", "git_rev"):
                continue
            try:
                r[k] = float(v) if v not in ("", "nan") else float("nan")
            except (TypeError, ValueError):
                pass
        r["seed"] = int(r["seed"])
        if "n_in_transit" in r and (r.get("stuck_rate") in (None, "") or r["stuck_rate"] != r["stuck_rate"]):
            # Records of an earlier version: the rate is derived from the counts they have.
            r["stuck_rate"] = float(r["n_in_transit"]) / float(r["n_trains"])
    return rows


def drop_records(path: Path | str, controller: str) -> int:
    """Remove ``controller``'s rows from a records CSV (its model changed, so they are stale).

    :return: the number of rows removed (0 if the file does not exist).
    """
    path = Path(path)
    if not path.exists():
        return 0
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    keep = [r for r in rows if r["controller"] != controller]
    if len(keep) < len(rows):
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=RECORD_FIELDS)
            writer.writeheader()
            writer.writerows(keep)
    return len(rows) - len(keep)


def evaluate(
    controllers: Sequence[ControllerSpec],
    levels: Sequence[LevelLike],
    seeds: Iterable[int],
    out_csv: Path | str,
    workers: int = 1,
    progress: bool = True,
    options: Optional[SimOptions] = None,
    backend: str = "local",
    address: Optional[str] = None,
    trajectories: Path | str | None = None,
) -> list[dict]:
    """Evaluate every controller on every (level, seed) and append records to ``out_csv``.

    Triples already in ``out_csv`` are skipped (resume). With ``workers > 1`` or the ``ray`` backend episodes
    run in separate processes; controllers must then be given by name or by a picklable factory.

    :param options: the simulator's options (:class:`~sb3_flatland.sim.options.SimOptions`, or a dict of its
        fields; None: the defaults). Records of other than the defaults carry them in their controller name
        (``NAME@SET``, ``NAME@shield``, ``NAME@SET,shield``).
    :param backend: where the episodes run (:data:`~sb3_flatland.parallel.BACKENDS`): ``local`` processes or
        ``ray``; the records are the same, only the order of the rows differs.
    :param address: ``ray``: the cluster's ``HOST:PORT`` (None: a local Ray instance of ``workers`` CPUs).
    :param trajectories: also write every episode run as a Flatland ``Trajectory``, one folder per episode
        (:func:`evaluate_episode`); episodes already in ``out_csv`` are skipped, and not written.
    :return: all rows of ``out_csv`` after the run.
    :raises UnknownNameError: for an unknown controller or decision set.
    :raises TakeoverError: for a take-over's spec (``FIRST>PCT%>THEN``, :func:`takeover_spec`) that cannot run.
    :raises BackendError: for an unknown backend, Ray not installed or a cluster that cannot be reached.
    """
    options = SimOptions.of(options)  # checked once
    check_backend(backend, address)
    out_csv = Path(out_csv)
    seeds = [check_seed(s) for s in seeds]
    lvls = [get_level(lv) for lv in levels]
    for spec in controllers:
        if isinstance(spec, str):
            check_spec(spec, options)  # fail fast on unknown names, and on specs that cannot run so
    done = done_episodes(out_csv)
    tasks = [
        (spec, lvl, seed, options, trajectories)
        for lvl in lvls
        for spec in controllers
        for seed in seeds
        if (controller_name(spec, options), lvl.name, seed) not in done
    ]
    return _append_records(out_csv, _evaluate_task, tasks, len(tasks), len(done), workers, progress, backend, address)


def check_spec(spec: str, options: Optional[SimOptions] = None) -> None:
    """Build ``spec``'s controller(s) once and refuse what cannot run under ``options``, before any episode runs.

    :param spec: a controller spec, or a take-over's (:func:`takeover_spec`).
    :raises UnknownNameError: for an unknown controller.
    :raises ValueError: for the shield with a Flatland-level controller.
    :raises TakeoverError: for a take-over's bad fraction, or a part that cannot hand over or take over.
    """
    parts = split_takeover_spec(spec)
    if parts is None:
        check_shield_applies(make_controller(spec), options, spec)
        return
    first, fraction, then = parts
    check_takeover(first, [fraction], [then], options)


def done_episodes(out_csv: Path | str) -> set[tuple[str, str, int]]:
    """The ``(controller, level, seed)`` keys of the records in ``out_csv`` (empty if it does not exist): the episodes a
    rerun skips."""
    return {(r["controller"], str(r["level"]), int(r["seed"])) for r in read_records(Path(out_csv))}


def _append_records(out_csv: Path, fn: Callable[[tuple], Union[EpisodeRecord, list[EpisodeRecord]]], tasks: list,
                    total: int, skipped: int, workers: int, progress: bool, backend: str,
                    address: Optional[str]) -> list[dict]:
    """Run ``fn`` over ``tasks`` and append every record it returns to ``out_csv`` as it comes (flushed and synced:
    an interrupted run keeps what finished).

    :param fn: a top-level function of a task (picklable, for the workers); it returns one record or a list.
    :param tasks: its tasks, each with its level (a :class:`~sb3_flatland.levels.Level`) at index 1: the largest
        levels run first, which keeps the workers busy until the end.
    :param total: the records the tasks will return (the progress bar's length).
    :param skipped: the records already in the file (named by the progress bar).
    :return: all rows of ``out_csv`` after the run.
    :raises ResultsFileError: for an existing file with other columns.
    """
    out_csv = Path(out_csv)
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    new_file = not out_csv.exists() or out_csv.stat().st_size == 0
    if not new_file:
        with out_csv.open(newline="") as f:
            header = next(csv.reader(f), [])
        if header != RECORD_FIELDS:
            _add_columns(out_csv, header)
    # Started before the file is touched: a missing Ray or an unreachable cluster fails here.
    results = run_tasks(fn, tasks, workers, backend=backend, address=address, initializer=init_worker,
                        order=lambda t: -t[1].n_trains)
    records = (r for got in results for r in (got if isinstance(got, list) else [got]))
    rev = git_revision()
    with out_csv.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RECORD_FIELDS)
        if new_file:
            writer.writeheader()
            f.flush()
        for record in _progress(records, total=total, enabled=progress, skipped=skipped):
            writer.writerow(record.row(rev))
            f.flush()
            os.fsync(f.fileno())
    return read_records(out_csv)


#: Columns this version added to the records: a file of the version before, with all columns but these, is rewritten
#: with them (empty) rather than refused.
_ADDED_COLUMNS = ("n_shield_holds", "stuck_rate")


def _add_columns(path: Path, header: list[str]) -> None:
    """Rewrite a records file of the version before this one (its columns are this version's but the added ones) with
    this version's columns, the added ones empty in its rows (they were not measured).

    :raises ResultsFileError: for a file with other columns.
    """
    if header != [c for c in RECORD_FIELDS if c not in _ADDED_COLUMNS]:
        raise ResultsFileError(f"{path} has other columns than this version writes; choose another output path")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RECORD_FIELDS, restval="")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def _progress(it: Iterator[EpisodeRecord], total: int, enabled: bool, skipped: int) -> Iterator[EpisodeRecord]:
    if not enabled:
        yield from it
        return
    from tqdm.auto import tqdm

    desc = f"episodes ({skipped} already done)" if skipped else "episodes"
    with tqdm(total=total, desc=desc, unit="ep") as bar:
        for rec in it:
            bar.set_postfix_str(f"{rec.controller} L{rec.level} s{rec.seed}: success {rec.metrics.success_rate:.2f}")
            bar.update(1)
            yield rec


# ------------------------------------------------------------------------------------------------------ take-overs
#: A take-over's record name (before its options): FIRST, the hand-over point in percent of T_max, THEN.
_TAKEOVER = re.compile(r"^(?P<first>[^>]+)>(?P<percent>\d+(?:\.\d*)?)%>(?P<then>[^>]+)$")


def check_fraction(fraction: float) -> float:
    """``fraction`` as a take-over's hand-over point: a number strictly between 0 and 1 (at 0 THEN plays the whole
    episode, at 1 nothing is left to take over), kept to the digits its record name writes (:func:`takeover_spec`), so
    that a record replays at the timestep it was made at.

    :raises TakeoverError: for a fraction outside (0, 1) or not a number.
    """
    try:
        value = float(fraction)
    except (TypeError, ValueError):
        raise TakeoverError(f"take-over fraction {fraction!r} is not a number") from None
    if not 0.0 < value < 1.0:  # NaN fails this too
        raise TakeoverError(f"take-over fraction {fraction!r} must lie strictly between 0 and 1 (a share of T_max)")
    return float(f"{value * 100:g}") / 100


def takeover_spec(first: str, fraction: float, then: str) -> str:
    """The record name of ``then`` taking over from ``first`` at ``fraction`` of T_max: ``FIRST>PCT%>THEN``
    (``greedy>10%>pp_decisions``; :func:`controller_name` appends the simulator's options, ``...@shield``).

    :raises TakeoverError: for a fraction outside (0, 1).
    """
    return f"{first}>{check_fraction(fraction) * 100:g}%>{then}"


def split_takeover_spec(spec: str) -> Optional[tuple[str, float, str]]:
    """``(first, fraction, then)`` of a take-over's record name (the inverse of :func:`takeover_spec`; its options
    split off first, :func:`split_controller_name`), or None for a spec that names no take-over."""
    m = _TAKEOVER.match(spec)
    if m is None:
        return None
    return m["first"], float(m["percent"]) / 100, m["then"]


def takeover_step(fraction: float, max_episode_steps: int) -> int:
    """The timestep at which THEN takes over: the first at or after ``fraction`` of ``max_episode_steps``.

    Rounded before the ceiling because ``0.1 * 100`` is 10.000000000000002 in floating point, which must mean step 10.
    """
    return max(1, math.ceil(round(check_fraction(fraction) * max_episode_steps, 6)))


def check_takes_over(controller: Controller, name: str) -> None:
    """Refuse a controller that cannot drive a take-over's shared simulator.

    A take-over hands one step-skipping, decision-level simulator from FIRST to THEN. A Flatland-level controller
    (``dla``, ``pp``) acts on Flatland actions at every timestep instead: it would need a simulator that skips nothing,
    and the decision-level side (``pp_decisions`` refuses one that does not skip) the other kind. The planner takes
    over as ``pp_decisions``, which plans from any state on reset.

    :param name: how the controller is named in the message.
    :raises TakeoverError: for a Flatland-level controller.
    """
    if isinstance(controller, FlatlandController):
        raise TakeoverError(
            f"{name} acts on Flatland actions at every timestep, not on decisions: it cannot hand over or take over a "
            "take-over's decision-level simulator mid-episode (the planner takes over as pp_decisions)")


def check_takeover(first: ControllerSpec, fractions: Sequence[float], thens: Sequence[ControllerSpec],
                   options: Optional[SimOptions] = None) -> None:
    """Refuse a take-over that cannot run, before any episode does: each fraction, and each controller built once.

    :raises TakeoverError: for a fraction outside (0, 1), no THEN, or a controller that cannot take part
        (:func:`check_takes_over`).
    :raises UnknownNameError: for an unknown controller.
    """
    for f in fractions:
        check_fraction(f)
    if not thens:
        raise TakeoverError("a take-over needs at least one THEN controller")
    for spec in [first, *thens]:
        name = controller_name(spec)
        built = _build(spec)
        check_takes_over(built, name)
        check_shield_applies(built, options, name)


def _release_routes(sim: Simulator) -> None:
    """Forget what the shield was told by the controller that drove until now (its routes, movers and binding,
    :meth:`~sb3_flatland.sim.shield.Shield.release`) and ask it again about the pending decisions: that controller no
    longer drives; the next one tells its own on reset (``pp_decisions``) or the shortest paths hold. None of it is in
    a snapshot, so a restore alone would leave the previous THEN's in place."""
    if sim.shield is not None and sim.shield.release():
        sim.refresh_masks()


def hand_over(first: Controller, sim: Simulator, fraction: float) -> SimSnapshot:
    """Reset ``first`` on the fresh ``sim`` and let it answer the decisions until ``fraction`` of T_max
    (:func:`takeover_step`; the simulator stands at the first timestep at or after it with a decision pending, or at
    the end); return the snapshot every THEN starts from.

    :raises TakeoverError: for a fraction outside (0, 1) or a Flatland-level ``first`` (:func:`check_takes_over`).
    """
    check_takes_over(first, first.name)
    step = takeover_step(fraction, sim.max_episode_steps)
    first.reset(sim)
    play_out(first, sim, until=step)
    _release_routes(sim)
    return sim.snapshot()


def take_over(controller: Controller, sim: Simulator, handed: Optional[SimSnapshot] = None) -> EpisodeMetrics:
    """Reset ``controller`` on ``sim`` where it stands (or, with ``handed``, where :func:`hand_over` left it) and let it
    play to the end; return the episode's metrics. An episode over already leaves nothing to decide: it is not reset.

    :raises TakeoverError: for a Flatland-level controller (:func:`check_takes_over`).
    """
    check_takes_over(controller, controller.name)
    if handed is not None:
        sim.restore(handed)
    _release_routes(sim)
    if not sim.done:
        controller.reset(sim)
        play_out(controller, sim)
    return sim.metrics()


def takeover_episodes(first: ControllerSpec, fraction: float, thens: Sequence[ControllerSpec], level: LevelLike,
                      seed: int, options: Optional[SimOptions] = None) -> list[EpisodeRecord]:
    """One episode of ``(level, seed)`` driven by ``first`` until ``fraction`` of its T_max (:func:`hand_over`), then
    finished by each of ``thens`` from that same state (:func:`take_over`); one record per THEN, named by
    :func:`takeover_spec`.

    Every THEN is reset on the live simulator where FIRST left it: restored from one snapshot (bit-identical), so the
    order of ``thens`` changes no record, and a record replays alone (:func:`evaluate_episode`). The wall time of a
    record is FIRST's part plus its THEN's, what the episode costs alone.

    :param first: drives the first part (a spec, a :class:`Controller` or a factory of one).
    :param fraction: the hand-over point, a share of T_max in (0, 1).
    :param thens: the controllers that take over (specs, controllers or factories).
    :param options: the simulator's options, shared by both parts (the shield guards FIRST and THEN alike).
    :raises TakeoverError: for a fraction outside (0, 1) or a controller that cannot take part
        (:func:`check_takes_over`).
    :raises UnknownNameError: for an unknown controller.
    """
    fraction = check_fraction(fraction)
    options = SimOptions.of(options)
    lvl = get_level(level)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        driver = _build(first)
        finishers = [_build(spec) for spec in thens]  # all built before anything runs: a bad one fails first
        for spec, controller in zip([first, *thens], [driver, *finishers]):
            check_takes_over(controller, controller_name(spec))
        sim = Simulator(make_env(lvl, seed), options=options)  # step-skipping: both sides answer decisions
        handed = hand_over(driver, sim, fraction)
        first_s = time.perf_counter() - start
        records = []
        for spec, controller in zip(thens, finishers):
            t0 = time.perf_counter()
            metrics = take_over(controller, sim, handed)
            name = controller_name(takeover_spec(controller_name(first), fraction, controller_name(spec)), options)
            records.append(EpisodeRecord(name, lvl.name, int(seed), metrics, first_s + time.perf_counter() - t0))
    return records


def _takeover_task(task: tuple) -> list[EpisodeRecord]:
    first, lvl, seed, fraction, thens, options = task
    return takeover_episodes(first, fraction, thens, lvl, seed, options)


def evaluate_takeovers(
    first: ControllerSpec,
    fractions: Sequence[float],
    thens: Sequence[ControllerSpec],
    levels: Sequence[LevelLike],
    seeds: Iterable[int],
    out_csv: Path | str,
    workers: int = 1,
    progress: bool = True,
    options: Optional[SimOptions] = None,
    backend: str = "local",
    address: Optional[str] = None,
) -> list[dict]:
    """Take-overs (:func:`takeover_episodes`) of every THEN from ``first`` at every fraction on every (level, seed),
    their records appended to ``out_csv`` as :func:`evaluate` appends its own (resumable: a rerun plays only the THENs
    an episode lacks, FIRST once for them).

    :param fractions: hand-over points, shares of T_max in (0, 1).
    :param options: the simulator's options (:class:`~sb3_flatland.sim.options.SimOptions`, a dict of its fields, or
        None: the defaults); records of other than the defaults carry them in their name (``...@shield``).
    :param backend: where the episodes run (:data:`~sb3_flatland.parallel.BACKENDS`).
    :param address: ``ray``: the cluster's ``HOST:PORT`` (None: a local Ray instance of ``workers`` CPUs).
    :return: all rows of ``out_csv`` after the run.
    :raises TakeoverError: for a fraction outside (0, 1), no THEN, or a controller that cannot take part.
    :raises UnknownNameError: for an unknown controller.
    :raises BackendError: for an unknown backend, Ray not installed or a cluster that cannot be reached.
    """
    options = SimOptions.of(options)
    check_backend(backend, address)
    check_takeover(first, fractions, thens, options)
    fractions = list(dict.fromkeys(check_fraction(f) for f in fractions))
    seeds = [check_seed(s) for s in seeds]
    lvls = [get_level(lv) for lv in levels]
    done = done_episodes(out_csv)
    first_name = controller_name(first)

    def record_name(fraction: float, then: ControllerSpec) -> str:
        return controller_name(takeover_spec(first_name, fraction, controller_name(then)), options)

    tasks, total = [], 0
    for lvl in lvls:
        for fraction in fractions:
            for seed in seeds:
                missing = [t for t in thens if (record_name(fraction, t), lvl.name, seed) not in done]
                if missing:
                    tasks.append((first, lvl, seed, fraction, missing, options))
                    total += len(missing)
    skipped = len(lvls) * len(fractions) * len(seeds) * len(thens) - total
    return _append_records(Path(out_csv), _takeover_task, tasks, total, skipped, workers, progress, backend, address)
