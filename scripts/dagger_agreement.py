#!/usr/bin/env python
"""How often a student agrees with the expert along trajectories it drove itself (a DAgger diagnostic).

The command is sb3_flatland.commands.dagger_agreement (also installed as the console script sb3-flatland-dagger-agreement)."""

from sb3_flatland.commands.dagger_agreement import main

if __name__ == "__main__":
    raise SystemExit(main())
