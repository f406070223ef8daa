#!/usr/bin/env python
"""The joint student's decision gate: imitation runs compared on label accuracy, agreement and roll-outs.

The command is sb3_flatland.commands.joint_probe (also installed as the console script sb3-flatland-joint-probe)."""

from sb3_flatland.commands.joint_probe import main

if __name__ == "__main__":
    raise SystemExit(main())
