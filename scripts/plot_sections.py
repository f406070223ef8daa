#!/usr/bin/env python
"""The section model of one map: its cells coloured by section kind, the holds of a decision set, a table per kind.

The command is sb3_flatland.commands.plot_sections (also installed as the console script sb3-flatland-plot-sections)."""

from sb3_flatland.commands.plot_sections import main

if __name__ == "__main__":
    raise SystemExit(main())
