"""Optuna studies: storage, samplers, pruners, worker processes, and the study's outputs.

The embedded default storage is Optuna's journal file ``results/optuna/{study}.journal`` (no server; several
processes on one machine share it through its file lock). Any Optuna RDB URL (``sqlite:///...``,
``postgresql://user:pass@host/db``) works unchanged, so many machines can work on one study. A study records
its target and search space (:func:`~sb3_flatland.tuning.spaces.signature`); the same storage and study name
resume it, with more trials, only under the same signature.
"""

from __future__ import annotations

import csv
import multiprocessing as mp
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Optional

from sb3_flatland.tuning.spaces import TuneError, check, grid_space, is_bc, signature

SIGNATURE_ATTR = "sb3_flatland_signature"


def storage_for(url: Optional[str], study_name: str, root: Path | str = "results/optuna") -> Any:
    """The Optuna storage of ``url`` (None: the journal file ``root/{study_name}.journal``).

    :raises TuneError: for a storage that cannot be opened or reached (one line).
    """
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    try:
        if url is None:
            path = Path(root) / f"{study_name}.journal"
            path.parent.mkdir(parents=True, exist_ok=True)
            return JournalStorage(JournalFileBackend(str(path)))
        return optuna.storages.RDBStorage(url)
    except Exception as exc:  # SQLAlchemy and the drivers raise many kinds
        raise TuneError(f"cannot open the storage {url!r}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


def sampler_for(name: str, target: str, seed: int = 0, repeats: int = 1) -> Any:
    import optuna

    if name == "grid":
        return optuna.samplers.GridSampler(grid_space(target, repeats), seed=seed)
    if name == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=4)
    return optuna.samplers.RandomSampler(seed=seed)


def pruner_for(target: str) -> Any:
    """A median pruner for PPO targets (fed by the intermediate evaluations); none for BC trials (one score each)."""
    import optuna

    if is_bc(target):
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0)


def open_study(study_name: str, target: str, sampler: str, storage: Any, seed: int = 0,
               settings: Optional[dict] = None, repeats: int = 1) -> Any:
    """Create the study, or load it if it exists with the same target, search space and trial ``settings``.

    :param settings: what every trial shares and its score depends on (level, dataset, budget, validation seeds);
        part of the study's :func:`~sb3_flatland.tuning.spaces.signature`, as are the ``repeats`` (network seeds per
        cell) of a BC target.
    :raises TuneError: if a study of that name exists with another target, sampler, search space or settings.
    """
    import optuna

    check(target, sampler)
    sig = signature(target, sampler, settings, repeats)
    existing = _summaries(storage)
    if study_name in existing:
        found = existing[study_name].user_attrs.get(SIGNATURE_ATTR)
        if found != sig:
            raise TuneError(f"study {study_name!r} exists with another target, search space or settings ({found}); use "
                            f"another --study-name or the study's own --target/--sampler and options")
    study = optuna.create_study(study_name=study_name, storage=storage, direction="maximize", load_if_exists=True,
                                sampler=sampler_for(sampler, target, seed, repeats), pruner=pruner_for(target))
    if study_name not in existing:
        study.set_user_attr(SIGNATURE_ATTR, sig)
        study.set_user_attr("target", target)
    return study


def _summaries(storage: Any) -> dict[str, Any]:
    """Optuna's study summaries of ``storage`` by study name."""
    import optuna

    return {s.study_name: s for s in optuna.get_all_study_summaries(storage, include_best_trial=False)}


def study_exists(storage: Any, study_name: str) -> bool:
    """Whether ``storage`` holds a study named ``study_name``."""
    return study_name in _summaries(storage)


def finished(study: Any) -> int:
    """Trials that ended (complete, pruned or failed)."""
    import optuna

    return sum(t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.FAIL)
               for t in study.get_trials(deepcopy=False))


def optimize(study: Any, objective: Callable, n_trials: int) -> None:
    """Run ``n_trials`` trials of ``objective`` in this process (a NaN trial is pruned by the objective itself)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study.optimize(objective, n_trials=n_trials, catch=())


def _worker(args: tuple) -> None:
    study_name, target, sampler, storage_url, root, seed, make_objective, n_trials, settings, repeats = args
    import torch

    torch.set_num_threads(1)  # one process per core
    study = open_study(study_name, target, sampler, storage_for(storage_url, study_name, root), seed, settings, repeats)
    optimize(study, make_objective(), n_trials)


def run_study(study_name: str, target: str, sampler: str, make_objective: Callable[[], Callable], n_trials: int,
              storage_url: Optional[str] = None, root: Path | str = "results/optuna", n_jobs: int = 1, seed: int = 0,
              progress: bool = True, settings: Optional[dict] = None, first_params: Optional[dict] = None,
              repeats: int = 1) -> Any:
    """Add ``n_trials`` trials to the study, over ``n_jobs`` worker processes sharing its storage; return the study.

    :param make_objective: a picklable (top-level) callable returning the objective; each worker builds its own.
    :param settings: the trials' shared settings (see :func:`open_study`).
    :param repeats: network seeds per cell of a BC target (see :func:`open_study`).
    :param first_params: parameters of a new study's first trial (enqueued; e.g. the shipped configuration's,
        :func:`~sb3_flatland.tuning.spaces.config_params`); the sampler draws any it leaves out.
    """
    storage = storage_for(storage_url, study_name, root)
    study = open_study(study_name, target, sampler, storage, seed, settings, repeats)
    if first_params and not study.trials:
        study.enqueue_trial(first_params, user_attrs={"enqueued": "the configuration's own values"})
    start = finished(study)
    shares = [n_trials // n_jobs + (1 if j < n_trials % n_jobs else 0) for j in range(n_jobs)]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_trials, desc=f"study {study_name}", unit="trial")
    if n_jobs == 1:
        if bar is not None:
            study.optimize(make_objective(), n_trials=n_trials, catch=(), callbacks=[lambda s, t: bar.update(1)])
        else:
            optimize(study, make_objective(), n_trials)
    else:
        ctx = mp.get_context("spawn")
        procs = [ctx.Process(target=_worker, args=((study_name, target, sampler, storage_url, str(root), seed + j + 1,
                                                     make_objective, share, settings, repeats),)) for j, share in enumerate(shares) if share]
        for p in procs:
            p.start()
        try:
            while any(p.is_alive() for p in procs):
                time.sleep(1.0)
                if bar is not None:
                    bar.n = min(finished(study) - start, n_trials)
                    bar.refresh()
        except KeyboardInterrupt:
            for p in procs:
                p.terminate()
            raise
        for p in procs:
            p.join()
        failed = [p.exitcode for p in procs if p.exitcode != 0]
        if failed:
            raise TuneError(f"{len(failed)} worker process(es) failed (exit codes {failed}); finished trials are kept")
    if bar is not None:
        bar.n = min(finished(study) - start, n_trials)
        bar.close()
    return study


def write_outputs(study: Any, out: Path | str, target: str, provenance: str = "",
                  trial_dir: Optional[Path | str] = None) -> dict[str, Path]:
    """Write the study's results next to ``out`` (a path prefix): ``OUT_trials.csv`` (every trial),
    ``OUT_history.png`` and ``OUT_importance.png`` (where Optuna can compute them), ``OUT_best.yml`` (the best
    parameters as a ``zoo_configs`` block, :func:`~sb3_flatland.tuning.spaces.config_block`), for a PPO study
    ``OUT_best_model.zip`` (the best trial's model, from ``trial_dir/trial_N/model.zip``) and, for an
    activation x width study, ``OUT_grid.md`` (with ``provenance``: the commands and wall times). Returns the
    paths written."""
    from sb3_flatland.tuning.spaces import TARGET_VIEW, config_block

    import optuna
    import yaml

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    trials = study.get_trials(deepcopy=False)
    keys = sorted({k for t in trials for k in t.params})
    attrs = sorted({k for t in trials for k in t.user_attrs})
    path = out.parent / f"{out.name}_trials.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "state", "value", "duration_s"] + keys + attrs + ["intermediate"])
        for t in trials:
            dur = (t.datetime_complete - t.datetime_start).total_seconds() if t.datetime_complete and t.datetime_start else ""
            w.writerow([t.number, t.state.name, "" if t.value is None else t.value, dur] + [t.params.get(k, "") for k in keys]
                       + [t.user_attrs.get(k, "") for k in attrs]
                       + [";".join(f"{s}:{v:.3f}" for s, v in sorted(t.intermediate_values.items()))])
    written["trials"] = path
    complete = [t for t in trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        return written
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization.matplotlib import plot_optimization_history, plot_param_importances

    from sb3_flatland.reporting import save_figure

    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the matplotlib backend of optuna.visualization is "experimental"
        ax = plot_optimization_history(study)
        path = out.parent / f"{out.name}_history.png"
        save_figure(ax.figure, path)
        written["history"] = path
        varied = [k for k in keys if len({t.params.get(k) for t in complete}) > 1]
        if len(complete) >= 2 and varied:
            try:
                ax = plot_param_importances(study)
                path = out.parent / f"{out.name}_importance.png"
                save_figure(ax.figure, path)
                written["importance"] = path
            except (RuntimeError, ValueError):  # too few distinct trials for the importance model
                pass
    plt.close("all")
    path = out.parent / f"{out.name}_best.yml"
    where = "zoo_configs/bc.yml stage" if is_bc(target) else "zoo_configs/maskable_ppo.yml section"
    if is_bc(target):  # the best cell, by its mean over network seeds
        (act, width), ts = max(_cells(complete).items(), key=lambda kv: _mean_sd([t.value for t in kv[1]])[0])
        params, what = {"activation": act, "width": width}, (
            f"Best cell ({act}, {width}) of study {study.study_name!r}: validation success "
            f"{_mean_sd([t.value for t in ts])[0]:.3f} (mean of {len(ts)} trial(s))")
    else:
        best = study.best_trial
        params, what = dict(best.params), f"Best trial {best.number} of study {study.study_name!r}: validation success {best.value:.3f}"
    path.write_text(f"# {what}.\n# Paste into a {where} ({TARGET_VIEW[target]}).\n"
                    + yaml.safe_dump({TARGET_VIEW[target]: config_block(target, params)}, sort_keys=False))
    written["best"] = path
    if not is_bc(target) and trial_dir is not None:
        model = Path(trial_dir) / f"trial_{study.best_trial.number}" / "model.zip"
        if model.is_file():  # trials of another machine keep their models there
            path = out.parent / f"{out.name}_best_model.zip"
            shutil.copyfile(model, path)
            written["best_model"] = path
    if {"activation", "width"} <= set(keys):
        written["grid"] = _grid_table(complete, out, provenance)
    return written


def _cells(complete: list) -> dict[tuple[str, int], list]:
    """Complete trials of an activation x width study by cell (every network seed of a cell together)."""
    cell: dict[tuple[str, int], list] = {}
    for t in complete:
        cell.setdefault((str(t.params["activation"]), int(t.params["width"])), []).append(t)
    return cell


def _mean_sd(values: list[float]) -> tuple[float, float]:
    m = sum(values) / len(values)
    return m, (sum((v - m) ** 2 for v in values) / (len(values) - 1)) ** 0.5 if len(values) > 1 else 0.0


def _grid_table(complete: list, out: Path, provenance: str = "") -> Path:
    """``OUT_grid.md``: per cell the validation success (mean and standard deviation over the cell's network seeds)
    and the mean BC validation loss; then the mean success per activation and per width over all their trials."""
    cell = _cells(complete)
    widths = sorted({w for _, w in cell})
    acts = sorted({a for a, _ in cell})
    lines = ["| activation | " + " | ".join(f"width {w}" for w in widths) + " |", "|---|" + "---|" * len(widths)]
    for a in acts:
        row = []
        for w in widths:
            ts = cell.get((a, w), [])
            if not ts:
                row.append("-")
                continue
            m, sd = _mean_sd([t.value for t in ts])
            loss = sum(t.user_attrs.get("val_loss", float("nan")) for t in ts) / len(ts)
            row.append(f"{m:.3f} (loss {loss:.3f})" if len(ts) == 1 else f"{m:.3f} ± {sd:.3f} (loss {loss:.3f}, {len(ts)} seeds)")
        lines.append(f"| {a} | " + " | ".join(row) + " |")
    margins = []
    for name, key in (("activation", lambda t: str(t.params["activation"])), ("width", lambda t: int(t.params["width"]))):
        groups: dict = {}
        for t in complete:
            groups.setdefault(key(t), []).append(t.value)
        margins.append(f"- mean success per {name}: " + ", ".join(
            f"{k} {_mean_sd(v)[0]:.3f} ± {_mean_sd(v)[1]:.3f} ({len(v)} trials)" for k, v in sorted(groups.items())))
    path = out.parent / f"{out.name}_grid.md"
    revs = sorted({str(t.user_attrs.get("git_rev", "")) for t in complete} - {""}) or ["not recorded"]
    path.write_text(f"# {out.name}: validation success (BC validation loss) per activation and hidden width\n\n"
                    "Cells: mean ± standard deviation over the cell's network seeds.\n\n"
                    + "\n".join(lines) + "\n\n" + "\n".join(margins)
                    + f"\n- git revision(s) of the trials: {', '.join(revs)}\n" + provenance)
    return path
