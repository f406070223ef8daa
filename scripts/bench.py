#!/usr/bin/env python
"""Speed of the simulator against Flatland itself, as ratios measured in one run.

The command is sb3_flatland.commands.bench (also installed as the console script sb3-flatland-bench)."""

from sb3_flatland.commands.bench import main

if __name__ == "__main__":
    raise SystemExit(main())
