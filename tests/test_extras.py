"""An extra the run requires fails its tests when it is missing; one it does not require is skipped."""

from __future__ import annotations

import pytest
from extras import REQUIRED_ENV, extra


def test_a_required_extra_that_is_missing_fails(monkeypatch):
    monkeypatch.setenv(REQUIRED_ENV, "ray,no_such_extra_module")
    with pytest.raises(ModuleNotFoundError, match="no_such_extra_module"):
        extra("no_such_extra_module")


def test_an_extra_that_is_not_required_is_skipped(monkeypatch):
    monkeypatch.delenv(REQUIRED_ENV, raising=False)
    with pytest.raises(pytest.skip.Exception):
        extra("no_such_extra_module")
