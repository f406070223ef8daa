#!/usr/bin/env python
"""Validation curves of training runs in one figure.

The command is sb3_flatland.commands.plot_training (also installed as the console script sb3-flatland-plot-training)."""

from sb3_flatland.commands.plot_training import main

if __name__ == "__main__":
    raise SystemExit(main())
