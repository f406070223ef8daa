#!/usr/bin/env python
"""Multi-agent PPO with RLlib on the trains' parallel env: one policy for dispatching, one for routing.

The command is sb3_flatland.commands.train_rllib (also installed as the console script sb3-flatland-train-rllib)."""

from sb3_flatland.commands.train_rllib import main

if __name__ == "__main__":
    raise SystemExit(main())
