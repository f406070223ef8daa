"""The section model (sim/sections.py) on hand-made rails, and its figure script."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from sb3_flatland.sim.rail_graph import RailGraph
from sb3_flatland.sim.sections import SectionKind, sections

sys.path.insert(0, os.path.dirname(__file__))
import rails  # noqa: E402
from rails import E, Train, build_env  # noqa: E402

J, S, P = int(SectionKind.JUNCTION), int(SectionKind.SINGLE), int(SectionKind.PARALLEL)


def model_of(rail, trains):
    graph = RailGraph(build_env(rail, trains, 30).rail)
    return graph, sections(graph)


def kinds_grid(graph, model):
    rail = model.cell_section >= 0
    out = np.full(graph.height * graph.width, -1)
    out[rail] = model.kind[model.cell_section[rail]]
    return out.reshape(graph.height, graph.width).tolist()


def test_passing_loop_main_line_and_siding_are_parallel_the_ends_single():
    # S = (1, 2) and M = (1, 5) are the junctions; between them the main line (1, 3)-(1, 4) and the siding
    # (0, 2)-(0, 5) are two lines joining the same two junctions; west and east of them, dead-end lines.
    graph, model = model_of(rails.passing_loop(), [Train((1, 1), E, (1, 6))])
    assert kinds_grid(graph, model) == [
        [-1, -1, P, P, P, P, -1, -1],
        [S, S, J, P, P, J, S, S],
    ]
    main, siding = model.cell_section[1 * 8 + 3], model.cell_section[0 * 8 + 2]
    assert model.n_cells[main] == 2 and model.n_cells[siding] == 4
    assert model.ends[main] == model.ends[siding] and len(model.ends[main]) == 2
    west = model.cell_section[1 * 8 + 0]
    assert model.dead_end[west] and not model.dead_end[main]
    assert model.cells_by_kind() == {"JUNCTION": 2, "SINGLE": 4, "PARALLEL": 6}
    # The paper's decision set holds only on the two facing switches; "signals" adds the last two cells before each.
    holds = model.holds(graph, "decision_points")
    assert holds[model.cell_section[1 * 8 + 2]] == 1 and holds[model.cell_section[1 * 8 + 5]] == 1 and holds.sum() == 2
    assert model.holds(graph, "signals").sum() > 2


def test_a_line_without_junctions_is_one_single_section():
    graph, model = model_of(rails.single_track(), [Train((0, 1), E, (0, 8))])
    assert kinds_grid(graph, model) == [[S] * 10]
    assert model.n_sections == 1 and model.dead_end[0] and model.ends[0] == ()


def test_fork_branches_are_single_lines_into_one_junction():
    graph, model = model_of(rails.fork(4), [Train((1, 1), E, (0, 6))])
    grid = kinds_grid(graph, model)
    assert grid[1][:4] == [S] * 4 and grid[1][4] == J
    assert (model.kind == J).sum() == 1 and (model.kind == S).sum() == 3
    assert sections(graph) is model  # cached per graph


def test_plot_sections_script_writes_the_figure_and_table(tmp_path):
    from sb3_flatland.commands import plot_sections

    out = tmp_path / "sections"
    assert plot_sections.main(["--level", "0", "--seed", "0", "--out", str(out)]) == 0
    text = (tmp_path / "sections.md").read_text()
    assert "| junction |" in text and "git revision" in text
    assert (tmp_path / "sections.png").stat().st_size > 1000
    with pytest.raises(SystemExit) as exc:
        plot_sections.main(["--level", "9", "--out", str(out)])
    assert exc.value.code == 2
