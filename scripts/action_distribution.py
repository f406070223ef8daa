#!/usr/bin/env python
"""Action distribution of a monolithic policy: OFF-MAP, ON-MAP BRANCH and ON-MAP HOLDING decisions, their Flatland actions.

The command is sb3_flatland.commands.action_distribution (also installed as the console script sb3-flatland-action-distribution)."""

from sb3_flatland.commands.action_distribution import main

if __name__ == "__main__":
    raise SystemExit(main())
