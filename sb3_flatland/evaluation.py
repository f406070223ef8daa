"""Run controllers over levels x seeds and write one record per episode.

Records are appended to a CSV as each episode finishes, so an interrupted run loses nothing and a
rerun skips the (controller, level, seed) triples already in the file. Each record carries the git
revision of the code that produced it. Every controller, baseline or
learned, is scored by the same :meth:`Simulator.metrics`.
"""

from __future__ import annotations

import csv
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional, Sequence, Union

from sb3_flatland.controllers import Controller, FlatlandController
from sb3_flatland.registry import make_controller
from sb3_flatland.errors import ResultsFileError
from sb3_flatland.levels import LevelLike, check_seed, get_level, make_env
from sb3_flatland.parallel import check_backend, init_worker, run_tasks
from sb3_flatland.reporting import git_revision
from sb3_flatland.sim.metrics import EpisodeMetrics
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator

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


def play_out(controller: Controller, sim: Simulator, on_step: Callable[[Simulator], None] | None = None) -> None:
    """Answer ``sim``'s decisions with the decision-level ``controller`` from where it stands to the episode's end
    (no reset: also for playing on from the middle of an episode)."""
    while not sim.done:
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
                     options: Optional[SimOptions] = None) -> EpisodeRecord:
    """Build the controller and the (level, seed) env, play the episode, return its record.

    :raises ValueError: for the shield with a Flatland-level controller (it answers no decisions to mask).
    """
    controller = _build(spec)
    lvl = get_level(level)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_shield_applies(controller, options, controller.name)
        sim = make_simulator(controller, lvl, seed, options=options)
        metrics = run_episode(controller, sim)
    return EpisodeRecord(controller_name(spec, options), lvl.name, int(seed), metrics,
                         time.perf_counter() - start)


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
    :return: all rows of ``out_csv`` after the run.
    :raises UnknownNameError: for an unknown controller or decision set.
    :raises BackendError: for an unknown backend, Ray not installed or a cluster that cannot be reached.
    """
    options = SimOptions.of(options)  # checked once
    check_backend(backend, address)
    out_csv = Path(out_csv)
    seeds = [check_seed(s) for s in seeds]
    lvls = [get_level(lv) for lv in levels]
    for spec in controllers:
        if isinstance(spec, str):
            check_shield_applies(make_controller(spec), options, spec)  # fail fast on unknown names, and on these
    done = {(r["controller"], str(r["level"]), int(r["seed"])) for r in read_records(out_csv)}
    tasks = [
        (spec, lvl, seed, options)
        for lvl in lvls
        for spec in controllers
        for seed in seeds
        if (controller_name(spec, options), lvl.name, seed) not in done
    ]
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    new_file = not out_csv.exists() or out_csv.stat().st_size == 0
    if not new_file:
        with out_csv.open(newline="") as f:
            header = next(csv.reader(f), [])
        if header != RECORD_FIELDS:
            _add_columns(out_csv, header)
    # Longest episodes (big levels) first keeps the workers busy until the end. Started before the file is
    # touched: a missing Ray or an unreachable cluster fails here.
    results = run_tasks(_evaluate_task, tasks, workers, backend=backend, address=address, initializer=init_worker,
                        order=lambda t: -t[1].n_trains)
    rev = git_revision()
    with out_csv.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RECORD_FIELDS)
        if new_file:
            writer.writeheader()
            f.flush()
        for record in _progress(results, total=len(tasks), enabled=progress, skipped=len(done)):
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
