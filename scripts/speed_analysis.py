#!/usr/bin/env python
"""Speed impact: active-train concurrency of constant vs fractional speed profiles (paper, "Speed Impact").

The command is sb3_flatland.commands.speed_analysis (also installed as the console script sb3-flatland-speed-analysis)."""

from sb3_flatland.commands.speed_analysis import main

if __name__ == "__main__":
    raise SystemExit(main())
