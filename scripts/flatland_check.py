#!/usr/bin/env python
"""Check our evaluation against Flatland's own PolicyRunner and TrajectoryEvaluator, metric by metric.

The command is sb3_flatland.commands.flatland_check (also installed as the console script sb3-flatland-flatland-check)."""

from sb3_flatland.commands.flatland_check import main

if __name__ == "__main__":
    raise SystemExit(main())
