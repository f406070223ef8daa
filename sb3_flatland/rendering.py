"""Animated GIFs of episodes, drawn by Flatland's own renderer with its headless PIL backend."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from sb3_flatland.controllers import Controller
from sb3_flatland.evaluation import make_simulator, run_episode
from sb3_flatland.levels import LevelLike
from sb3_flatland.sim.metrics import EpisodeMetrics
from sb3_flatland.sim.options import SimOptions
from sb3_flatland.sim.simulator import Simulator


def renderer(sim: Simulator, size: int = 600):
    """Flatland's renderer of ``sim``'s env (headless PIL backend), ``size`` pixels square."""
    from flatland.utils.rendertools import AgentRenderVariant, RenderTool

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return RenderTool(sim.env, gl="PILSVG", agent_render_variant=AgentRenderVariant.AGENT_SHOWS_OPTIONS_AND_BOX,
                          screen_width=size, screen_height=size)


def frame(tool) -> np.ndarray:
    """uint8 ``[height, width, channels]`` image of the env's current state, drawn by ``tool`` (:func:`renderer`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tool.render_env(show=False, frames=False, show_observations=False, show_predictions=False)
        return tool.get_image()


def render_episode(controller: Controller, level: LevelLike, seed: int, path: Path | str, fps: int = 5, size: int = 600,
                   options: SimOptions | None = None) -> EpisodeMetrics:
    """Play one episode timestep by timestep and save every frame to the animated GIF ``path``.

    :param options: the simulator's options (:class:`~sb3_flatland.sim.options.SimOptions`), as for the evaluator.
    :param fps: frames (timesteps) per second of the GIF.
    :param size: width and height of the frames in pixels.
    :return: the episode's metrics (same as the evaluator's for this (level, seed)).
    """
    from PIL import Image

    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"render path {str(path)!r} must end in .gif")
    path.parent.mkdir(parents=True, exist_ok=True)
    # Every timestep is a frame, so no step-skipping (the outcome is the same: skipped steps ask nobody).
    sim = make_simulator(controller, level, seed, skip_steps=False, options=options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tool = renderer(sim, size)
        frames = []

        def grab(_sim=None) -> None:
            frames.append(Image.fromarray(frame(tool)).convert("RGB").quantize(colors=128))

        grab()
        metrics = run_episode(controller, sim, on_step=grab)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return metrics
