#!/usr/bin/env python
"""Rename a controller in committed results (records and the reports written from them).

The command is sb3_flatland.commands.rename_controller."""

from sb3_flatland.commands.rename_controller import main

if __name__ == "__main__":
    raise SystemExit(main())
