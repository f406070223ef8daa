"""Optional extras in tests: skipped where they are not installed, required where the run says they are.

``make test`` installs the ``ray`` extra and sets ``SB3_FLATLAND_REQUIRE_EXTRAS=ray``, so a missing or broken Ray
fails its tests there instead of skipping them.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

import pytest

REQUIRED_ENV = "SB3_FLATLAND_REQUIRE_EXTRAS"


def required() -> set[str]:
    return {m.strip() for m in os.environ.get(REQUIRED_ENV, "").split(",") if m.strip()}


def extra(module: str) -> ModuleType:
    """The module of an optional extra: imported (an ImportError fails the test) when the run requires it,
    otherwise as :func:`pytest.importorskip`."""
    if module in required():
        return importlib.import_module(module)
    return pytest.importorskip(module, exc_type=ImportError)  # installed but unusable counts as absent
