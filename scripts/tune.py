#!/usr/bin/env python
"""Optuna studies: the paper's activation x width grid of the MADS / MAPF networks, and MaskablePPO tuning.

The command is sb3_flatland.commands.tune (also installed as the console script sb3-flatland-tune)."""

from sb3_flatland.commands.tune import main

if __name__ == "__main__":
    raise SystemExit(main())
