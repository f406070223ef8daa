"""Suite-wide settings: the summary line that counts tests of behaviour apart from doc checks."""

from __future__ import annotations


def pytest_terminal_summary(terminalreporter) -> None:
    passed = terminalreporter.stats.get("passed", [])
    doc = sum(1 for r in passed if "doc" in r.keywords)
    failed = len(terminalreporter.stats.get("failed", [])) + len(terminalreporter.stats.get("error", []))
    behaviour = len(passed) - doc
    terminalreporter.write_line(f"passed: {behaviour} test{'s' * (behaviour != 1)} of behaviour, "
                                f"{doc} doc check{'s' * (doc != 1)}"
                                + (f"; {failed} failed" if failed else ""))
