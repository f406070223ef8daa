"""Train the Maze-Flatland layers by imitation: DAgger on an expert with behavioural cloning.

Examples::

    python scripts/train_bc.py --view routing                                   # MAPF, pp_decisions dispatching
    python scripts/train_bc.py --view dispatch --driver routing=logs/bc/routing_1/routing.zip
    python scripts/train_bc.py --view joint --init dispatch=logs/bc/dispatch_1/dispatch.zip \\
        --init routing=logs/bc/routing_1/routing.zip
    python scripts/train_bc.py --resume logs/bc/routing_1                        # continue an interrupted run
    python scripts/train_bc.py --resume logs/bc/routing_1 --iterations 6         # or extend a finished one
    python scripts/train_bc.py --recipe paper --export results/paper_recipe      # the paper's MCTS/BC recipe

Settings come from ``--conf`` (``zoo_configs/bc.yml``, one section per view). Runs live in
``logs/bc/{view}_{N}/`` (see :mod:`sb3_flatland.training.dagger`); ``--export DIR`` copies the best models,
the config, the command and the curve there (how ``results/maze/`` is made; ``make maze`` then moves the
models into the package, ``sb3_flatland/models/``).

``--recipe NAME`` runs the stages of a recipe of ``--conf`` in order (:mod:`sb3_flatland.training.recipe`),
in ``logs/bc/{NAME}_{N}/``; ``--resume`` continues it too.
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import yaml

from sb3_flatland.training.trajectories import LAYERS

from sb3_flatland.cli import (
    ArgumentParser, add_backend_options, check_backend_options, command_line, fail, interrupt_on_termination, key_value_pairs,
    positive_int,
)
from sb3_flatland.registry import resolve_partner

ROOT = Path(__file__).resolve().parents[2]  # the repository of an editable install


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="train_bc.py", description="DAgger + behavioural cloning of an expert into the MADS/MAPF policies.")
    p.add_argument("--view", default="routing",
                   help="the config section: routing (default), dispatch, joint, or another section of --conf")
    p.add_argument("--recipe", help="run the stages of a recipe of --conf in order (e.g. paper) instead of one --view section")
    p.add_argument("--conf", default=str(ROOT / "zoo_configs" / "bc.yml"), help="settings YAML (default zoo_configs/bc.yml)")
    p.add_argument("--expert", help="the expert (overrides the config): pp_decisions, conflict_aware, greedy")
    p.add_argument("--driver", action="append", default=[], metavar="LAYER=SPEC",
                   help="who drives a non-learned layer: expert, a partner name or a model path (repeatable)")
    p.add_argument("--init", action="append", default=[], metavar="LAYER=MODEL", help="starting model of a learned layer (repeatable)")
    p.add_argument("--iterations", type=positive_int, help="DAgger iterations (overrides the config; extends a resumed run)")
    p.add_argument("--episodes-per-level", type=positive_int, help="episodes per training level and iteration (overrides the config)")
    add_backend_options(p, workers=2, workers_help="processes for collection and validation", runs="collection and validation episodes",
                        note="; cloning runs in this process either way")
    p.add_argument("--torch-threads", type=positive_int, default=1,
                   help="torch threads of the cloning (default 1: small networks gain little from more, and they "
                   "slow down badly when the cores are busy)")
    p.add_argument("--log-root", default=str(ROOT / "logs"), help="root of the run folders (default logs/): runs go to ROOT/bc/VIEW_N")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run folder with its own config")
    p.add_argument("--export", metavar="DIR", help="at the end, copy the best models, config, command and curve to DIR")
    p.add_argument("--export-trained", action="store_true",
                   help="with --export: the best iteration trained in this run, even where the starting models (--init) "
                   "validated better (to measure what the run made of them)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> int:
    interrupt_on_termination()
    parser = build_parser()
    args = parser.parse_args(argv)
    argv_used = argv if argv is not None else sys.argv[1:]
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.training.dagger import DaggerConfig
    from sb3_flatland.training.sb3 import next_run_dir

    prog = parser.prog
    if args.export_trained and not args.export:
        fail(prog, "--export-trained needs --export DIR")
    check_backend_options(prog, args)
    saved = None
    if args.resume:
        run_dir = Path(args.resume)
        if not (run_dir / "config.yml").is_file():
            fail(prog, f"--resume {args.resume!r} is not a run folder of train_bc.py (no config.yml)")
        saved = yaml.safe_load((run_dir / "config.yml").read_text())
    if args.recipe or (saved and "recipe" in saved):
        return run_recipe_command(args, prog, argv_used, saved)
    if saved:
        view, section = saved["view"], saved["section"]
    else:
        view = args.view
        data = read_conf(prog, args.conf)
        if view not in data:
            fail(prog, f"unknown view {view!r}: {args.conf} has no such section (has: {', '.join(map(str, data))})")
        section = dict(data[view])
        run_dir = None
    section = dict(section)
    if args.expert:
        section["expert"] = args.expert
    if args.driver:
        section["drivers"] = {**(section.get("drivers") or {}), **key_value_pairs(prog, "--driver", args.driver, "LAYER=SPEC")}
    if args.init:
        section["init"] = {**(section.get("init") or {}), **key_value_pairs(prog, "--init", args.init, "LAYER=MODEL")}
    for key in ("iterations", "episodes_per_level"):
        if getattr(args, key) is not None:
            section[key] = getattr(args, key)
    try:
        cfg = DaggerConfig.from_section(section, view)
        for layer, spec in cfg.drivers.items():
            if spec != "expert":
                from sb3_flatland.training.trajectories import LAYERS

                resolve_partner(spec, LAYERS[layer])  # a bad partner fails here, before any folder is made
        for layer in cfg.learn:
            if layer not in cfg.drivers and layer in cfg.init:
                _check_init(cfg.init[layer], layer, cfg.decision_set)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    check_backend_options(prog, args, connect=True)

    if run_dir is None:
        run_dir = next_run_dir(Path(args.log_root), "bc", view)
    (run_dir / "config.yml").write_text(yaml.safe_dump({"view": view, "section": section}, sort_keys=False))
    command = command_line(__file__, argv_used)
    with (run_dir / "command.txt").open("a") as f:
        f.write(command + "\n")
    print(f"run folder {run_dir}")
    import torch

    torch.set_num_threads(args.torch_threads)
    from sb3_flatland.training.dagger import run_dagger

    start = time.perf_counter()
    try:
        rows = run_dagger(run_dir, cfg, workers=args.workers, progress=not args.no_progress, backend=args.backend,
                          address=args.address)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished episodes and iterations are kept; continue with --resume {run_dir}", file=sys.stderr)
        return 130
    with (run_dir / "training_time.txt").open("a") as f:
        f.write(f"{len(rows)} iterations, {time.perf_counter() - start:.1f} s this session, workers={args.workers}\n")
    print((run_dir / "curve.md").read_text())
    if args.export:
        k = export(run_dir, Path(args.export), cfg.learn, view, trained=args.export_trained)
        print(f"exported the models of iteration {k} of {run_dir} to {args.export}")
    return 0


def read_conf(prog: str, conf: str) -> dict:
    """The parsed settings YAML (one line and exit 2 if missing or not YAML)."""
    path = Path(conf)
    if not path.is_file():
        fail(prog, f"config file {str(path)!r} does not exist")
    try:
        return yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        fail(prog, f"{path}: not valid YAML ({str(exc).splitlines()[0]})")


def run_recipe_command(args, prog: str, argv_used: list[str], saved: dict | None) -> int:
    """``--recipe NAME`` (or ``--resume`` of a recipe's run folder): every stage in order."""
    from sb3_flatland.errors import Sb3FlatlandError
    from sb3_flatland.training.recipe import last_stage_of, recipe_stages, run_recipe
    from sb3_flatland.training.sb3 import next_run_dir

    overrides = [flag for flag, value in (("--expert", args.expert), ("--driver", args.driver), ("--init", args.init),
                                           ("--iterations", args.iterations), ("--episodes-per-level", args.episodes_per_level))
                 if value]
    if overrides:
        fail(prog, f"{', '.join(overrides)} cannot be used with a recipe: its stages are set in the config")
    if saved is None:
        data = read_conf(prog, args.conf)
        name = args.recipe
    else:
        if args.recipe and args.recipe != saved.get("recipe"):
            fail(prog, f"--resume {args.resume!r} is a run of {saved.get('view') or saved.get('recipe')!r}, not of recipe {args.recipe!r}")
        data, name = {"recipes": {saved["recipe"]: [s for s, _ in saved["stages"]]}, **dict(saved["stages"])}, saved["recipe"]
    try:
        stages = recipe_stages(data, name)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    check_backend_options(prog, args, connect=True)
    run_dir = Path(args.resume) if saved is not None else next_run_dir(Path(args.log_root), "bc", name)
    (run_dir / "config.yml").write_text(yaml.safe_dump({"recipe": name, "stages": [list(s) for s in stages]}, sort_keys=False))
    with (run_dir / "command.txt").open("a") as f:
        f.write(command_line(__file__, argv_used) + "\n")
    print(f"run folder {run_dir}")
    import torch

    torch.set_num_threads(args.torch_threads)
    start = time.perf_counter()
    try:
        run_recipe(run_dir, stages, workers=args.workers, progress=not args.no_progress, backend=args.backend,
                   address=args.address)
    except Sb3FlatlandError as exc:
        fail(prog, str(exc))
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished episodes, iterations and stages are kept; continue with --resume {run_dir}",
              file=sys.stderr)
        return 130
    with (run_dir / "training_time.txt").open("a") as f:
        f.write(f"{len(stages)} stages, {time.perf_counter() - start:.1f} s this session, workers={args.workers}\n")
    print((run_dir / "curve.md").read_text())
    if args.export:
        out = Path(args.export)
        out.mkdir(parents=True, exist_ok=True)
        for layer in LAYERS:
            stage = last_stage_of(stages, layer)
            if stage is not None:
                shutil.copyfile(run_dir / stage / f"{layer}.zip", out / f"{layer}.zip")
        for file in ("config.yml", "command.txt", "curve.md", "curve.csv", "curve.png", "training_time.txt"):
            shutil.copyfile(run_dir / file, out / f"{name}_{file}")
        for stage, _ in stages:
            shutil.copyfile(run_dir / stage / "curve.md", out / f"{stage}_curve.md")
        (out / f"{name}_run_folder.txt").write_text(f"{run_dir}\n")
        print(f"exported the final models of {run_dir} to {out}")
    return 0


def _check_init(path: str, layer: str, decision_set: str) -> None:
    from sb3_flatland.controllers.policy import PolicyController
    from sb3_flatland.training.sb3 import check_checkpoint_decision_set

    PolicyController.load(path, view=layer)
    check_checkpoint_decision_set(path, decision_set)


def export(run_dir: Path, out: Path, layers, view: str, trained: bool = False) -> int:
    """Copy the best models of ``run_dir`` into ``out`` as ``LAYER.zip``, and its provenance as ``VIEW_config.yml``,
    ``VIEW_command.txt``, ``VIEW_curve.md`` ... (one set per stage: a later stage does not overwrite an earlier one's).

    :param trained: copy the best iteration trained in the run (by validation success), not the starting models
        even where they validated better.
    :return: the iteration copied (-1: the starting models).
    """
    from sb3_flatland.training.dagger import read_curve

    out.mkdir(parents=True, exist_ok=True)
    rows = [r for r in read_curve(run_dir) if not trained or int(r["iteration"]) >= 0]
    k = int(max(rows, key=lambda r: (float(r["val_success"]), int(r["iteration"])))["iteration"])
    for layer in layers:
        src = run_dir / f"iter_{k}" / f"{layer}.zip" if trained else run_dir / f"{layer}.zip"
        shutil.copyfile(src, out / f"{layer}.zip")
    (out / f"{view}_exported_iteration.txt").write_text(
        f"{k}\n" + ("(--export-trained: the best iteration trained in the run)\n" if trained else ""))
    for name in ("config.yml", "command.txt", "curve.md", "curve.csv", "curve.png", "best_iteration.txt", "training_time.txt"):
        if (run_dir / name).exists():
            shutil.copyfile(run_dir / name, out / f"{view}_{name}")
    (out / f"{view}_run_folder.txt").write_text(f"{run_dir}\n")
    return k


if __name__ == "__main__":
    sys.exit(main())
