"""The section model of one map as a figure and a table (:mod:`sb3_flatland.sim.sections`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sb3_flatland.reporting import save_figure
from sb3_flatland.sim.decision_sets import DECISION_SETS, decision_states
from sb3_flatland.sim.rail_graph import RailGraph
from sb3_flatland.sim.sections import SectionKind, Sections

#: Colour of each section kind in the figure (no rail: white).
KIND_COLOURS = {SectionKind.JUNCTION: "#444444", SectionKind.SINGLE: "#d62728", SectionKind.PARALLEL: "#2ca02c"}
KIND_LABELS = {SectionKind.JUNCTION: "junction", SectionKind.SINGLE: "single line (no passing)",
               SectionKind.PARALLEL: "parallel line (passing possible)"}


def sections_table(graph: RailGraph, model: Sections) -> str:
    """Markdown: per kind, its sections, rail cells, and holding states of every decision set."""
    sets = list(DECISION_SETS)
    head = "| kind | sections | cells | " + " | ".join(f"holds ({s})" for s in sets) + " |"
    rows = [head, "|" + "---|" * (3 + len(sets))]
    holds = {s: model.holds(graph, s) for s in sets}
    for k in SectionKind:
        mine = model.kind == k
        rows.append(f"| {KIND_LABELS[k]} | {int(mine.sum())} | {int(model.n_cells[mine].sum())} | "
                    + " | ".join(str(int(holds[s][mine].sum())) for s in sets) + " |")
    return "\n".join(rows)


def plot_sections(graph: RailGraph, model: Sections, path: Path | str, decision_set: str, title: str = "") -> Path:
    """The map's cells coloured by section kind, with a dot on every cell holding a state of ``decision_set``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    h, w = graph.height, graph.width
    kind = np.full(h * w, -1, dtype=np.int64)
    rail = model.cell_section >= 0
    kind[rail] = model.kind[model.cell_section[rail]]
    colours = ["#ffffff"] + [KIND_COLOURS[k] for k in SectionKind]
    fig, ax = plt.subplots(figsize=(max(4.0, w / 4), max(4.0, h / 4) + 0.8))
    ax.imshow((kind + 1).reshape(h, w), cmap=ListedColormap(colours), vmin=0, vmax=len(colours) - 1, interpolation="nearest")
    held = np.flatnonzero(decision_states(graph, decision_set).reshape(-1, 4).any(axis=1))
    ax.scatter(held % w, held // w, s=6, c="#1f77b4", marker="o", label=f"holds ({decision_set})")
    ax.set_xticks([])
    ax.set_yticks([])
    handles = [Patch(color=KIND_COLOURS[k], label=KIND_LABELS[k]) for k in SectionKind]
    handles.append(ax.collections[0])
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.01), ncol=2, fontsize=7, frameon=False)
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(fig, path)
