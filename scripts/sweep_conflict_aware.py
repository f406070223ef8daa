#!/usr/bin/env python
"""Pick the ConflictAwareDispatcher's margin / any-vs-all rule on development seeds (not the evaluation seeds).

The command is sb3_flatland.commands.sweep_conflict_aware (also installed as the console script sb3-flatland-sweep-conflict-aware)."""

from sb3_flatland.commands.sweep_conflict_aware import main

if __name__ == "__main__":
    raise SystemExit(main())
