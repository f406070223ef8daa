#!/usr/bin/env python
"""How well controllers survive actions that are not their own: metrics against the probability of a foreign answer.

The command is sb3_flatland.commands.expert_robustness (also installed as the console script sb3-flatland-expert-robustness)."""

from sb3_flatland.commands.expert_robustness import main

if __name__ == "__main__":
    raise SystemExit(main())
