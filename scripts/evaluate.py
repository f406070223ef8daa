#!/usr/bin/env python
"""Evaluate controllers on the paper's levels: per-episode CSV, markdown summary with 95% CIs, PNG figure.

The command is sb3_flatland.commands.evaluate (also installed as the console script sb3-flatland-evaluate)."""

from sb3_flatland.commands.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
