#!/usr/bin/env python
"""How often the shield masks a planner's own moves, with and without the shield's rule in the planner.

The command is sb3_flatland.commands.plan_admissibility (also installed as the console script
sb3-flatland-plan-admissibility)."""

from sb3_flatland.commands.plan_admissibility import main

if __name__ == "__main__":
    raise SystemExit(main())
