#!/usr/bin/env python
"""Train a view with MaskablePPO (or PPO) and evaluate the result with the shared evaluator.

The command is sb3_flatland.commands.train_sb3 (also installed as the console script sb3-flatland-train-sb3)."""

from sb3_flatland.commands.train_sb3 import main

if __name__ == "__main__":
    raise SystemExit(main())
