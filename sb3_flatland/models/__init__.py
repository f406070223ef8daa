"""The checkpoints shipped with the package, and where each came from.

The files are package data (installed with the package, read from beside this module, never from a checkout's
``results/``). Each entry of :data:`SHIPPED_MODELS` names its file, the view it was trained on and its
provenance: the recipe and the stage's command that trained it, and the git revision they ran at. The training
reports (curves, configs, commands, wall times) stay in the repository's ``results/`` folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sb3_flatland.errors import UnknownNameError

#: The folder of the shipped files (this package's own).
MODELS_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ShippedModel:
    """One shipped checkpoint.

    :param name: registry name (:func:`model_path`).
    :param file: file name inside this package.
    :param view: the layer it answers (``dispatch``: MADS, ``routing``: MAPF); for an SB3 checkpoint, the view it was
        trained on.
    :param recipe: how it was made (make target and config section).
    :param command: the stage's command, as recorded when it ran (it names the paths of that time).
    :param revision: the git revision the recipe ran at.
    :param selected: which of the stage's models was shipped, and why.
    :param reports: where the stage's training reports are, in the repository.
    :param format: ``sb3``: an SB3 checkpoint (:class:`~sb3_flatland.controllers.policy.PolicyController`);
        ``judge``: a saved judge (:func:`~sb3_flatland.nets.judge.load_judge`); ``student``: a fitted student of a
        planner (:class:`~sb3_flatland.nets.student.FittedStudent`).
    """

    name: str
    file: str
    view: str
    recipe: str
    command: str
    revision: str
    selected: str
    reports: str
    format: str = "sb3"

    @property
    def path(self) -> Path:
        return MODELS_DIR / self.file


_MAZE_PAPER_RECIPE = "make maze_paper: DAgger + behavioural cloning of pp_decisions (scripts/train_bc.py, zoo_configs/bc.yml section {})"
_JOINT = "; the joint stage that followed (both layers learned) beat neither, so its starting models were kept"

_PROBE_COMMAND = ("python scripts/information_probe.py --expert rescheduler --variants paper+oracle_wait --levels 2-4 "
                  "--speed-profiles constant fractional --train-seeds 60 --test-seeds 20 --rollout-seeds 20 --epochs 20 "
                  "--final-levels 0-4 --final-seeds 50 --workers 2 --work logs/maze_speeds --out results/maze_speeds "
                  "--no-progress")

def _student(layer: str) -> ShippedModel:
    """The shipped ``maze``'s student of ``layer`` (``dispatch`` or ``routing``)."""
    return ShippedModel(
        name=f"maze_{layer}", file=f"maze_{layer}.student", view=layer, format="student",
        recipe="make maze: the information probe with the rescheduler as expert at both speed profiles "
               "(scripts/information_probe.py); its paper+oracle_wait models",
        command=_PROBE_COMMAND, revision="f87c064",
        selected="the probe's variant paper+oracle_wait (the paper's observation and the plan's wait before the "
                 "train's next move), the best of its variants on the roll-out seeds 980-999 "
                 "(results/information_probe_rescheduler.md), fitted again at both speed profiles",
        reports="results/maze_speeds*.md")


#: Every shipped checkpoint by name.
SHIPPED_MODELS: dict[str, ShippedModel] = {m.name: m for m in (
    ShippedModel(
        name="maze_paper_routing", file="maze_routing.zip", view="routing",
        recipe=_MAZE_PAPER_RECIPE.format("routing"),
        command="python scripts/train_bc.py --view routing --log-root logs/maze --export results/maze --no-progress",
        revision="40cfb2d", selected="iteration 3 of its DAgger iterations 0-5, the best on the validation seeds" + _JOINT,
        reports="results/maze/routing_*"),
    ShippedModel(
        name="maze_paper_dispatch", file="maze_dispatch.zip", view="dispatch",
        recipe=_MAZE_PAPER_RECIPE.format("dispatch"),
        command="python scripts/train_bc.py --view dispatch --driver routing=results/maze/routing.zip "
                "--log-root logs/maze --export results/maze --no-progress",
        revision="40cfb2d", selected="iteration 2 of its DAgger iterations 0-2, the best on the validation seeds "
                                     "(validated within the dispatch guard)" + _JOINT,
        reports="results/maze/dispatch_*"),
    _student("dispatch"),
    _student("routing"),
    ShippedModel(
        name="judge_dispatch", file="judge_dispatch.judge", view="dispatch", format="judge",
        recipe="make judge: the judge of release advantages, trained on its own shielded roll-outs behind greedy "
               "routing (scripts/train_judge.py), then a threshold and margin per train count chosen on validation "
               "seeds 900-949 (scripts/tune_judge.py)",
        command="python scripts/tune_judge.py --judge results/judge/greedy_advantage/best.judge --router greedy "
                "--levels 0-4 --shield --validation-seeds 50 --thresholds 0.0 0.3 0.4 0.5 0.6 --margins 0.0 0.1 0.2 "
                "0.3 1.0 --workers 2 --out results/judge_tuning/greedy --no-progress",
        revision="40fe89e", selected="the tuning's tuned.judge: the trained judge (the best of its rounds 0-2 on "
                                     "its validation seeds) with each level's best setting, keyed by its train count",
        reports="results/judge_tuning/greedy/*"),
)}


def model_path(name: str) -> Path:
    """The installed file of the shipped model ``name``.

    :raises UnknownNameError: for a name that :data:`SHIPPED_MODELS` does not hold.
    """
    try:
        return SHIPPED_MODELS[name].path
    except KeyError:
        raise UnknownNameError(f"unknown shipped model {name!r}; known: {', '.join(SHIPPED_MODELS)}") from None


__all__ = ["MODELS_DIR", "SHIPPED_MODELS", "ShippedModel", "model_path"]
