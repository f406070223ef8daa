#!/usr/bin/env python
"""Train the Maze-Flatland layers by imitation: DAgger on an expert with behavioural cloning.

The command is sb3_flatland.commands.train_bc (also installed as the console script sb3-flatland-train-bc)."""

from sb3_flatland.commands.train_bc import main

if __name__ == "__main__":
    raise SystemExit(main())
