#!/usr/bin/env python
"""The paper's ablation: every dispatcher with every router, one command.

The command is sb3_flatland.commands.ablation (also installed as the console script sb3-flatland-ablation)."""

from sb3_flatland.commands.ablation import main

if __name__ == "__main__":
    raise SystemExit(main())
