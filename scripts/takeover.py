#!/usr/bin/env python
"""Take-overs: FIRST starts each episode, every THEN finishes it from the state FIRST left (per-episode CSV, markdown
summary with 95% CIs, PNG figure).

The command is sb3_flatland.commands.takeover (also installed as the console script sb3-flatland-takeover)."""

from sb3_flatland.commands.takeover import main

if __name__ == "__main__":
    raise SystemExit(main())
