"""The command-line programs: one module per script of ``scripts/`` (``python scripts/NAME.py`` runs
``sb3_flatland.commands.NAME.main``; the console entry points ``sb3-flatland-NAME`` run the same).

Each module only parses its options and calls into the library; ``main(argv=None)`` returns the exit code.
The options and the report tail they share are in :mod:`sb3_flatland.cli`.
"""
