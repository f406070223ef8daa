#!/usr/bin/env python
"""Train a judge dispatcher on its own shielded roll-outs behind a router.

The command is sb3_flatland.commands.train_judge (also installed as the console script sb3-flatland-train-judge)."""

from sb3_flatland.commands.train_judge import main

if __name__ == "__main__":
    raise SystemExit(main())
