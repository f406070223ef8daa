#!/usr/bin/env python
"""The information probe: the student with the expert's plan, the forecast or the paper's observation alone.

The command is sb3_flatland.commands.information_probe (also installed as the console script
sb3-flatland-information-probe)."""

from sb3_flatland.commands.information_probe import main

if __name__ == "__main__":
    raise SystemExit(main())
