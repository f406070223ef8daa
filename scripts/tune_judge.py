#!/usr/bin/env python
"""Choose a saved judge's release threshold and margin per level on validation seeds.

The command is sb3_flatland.commands.tune_judge (also installed as the console script sb3-flatland-tune-judge)."""

from sb3_flatland.commands.tune_judge import main

if __name__ == "__main__":
    raise SystemExit(main())
