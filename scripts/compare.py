#!/usr/bin/env python
"""One comparison of every method: per-episode records of several evaluations side by side.

The command is sb3_flatland.commands.compare (also installed as the console script sb3-flatland-compare)."""

from sb3_flatland.commands.compare import main

if __name__ == "__main__":
    raise SystemExit(main())
