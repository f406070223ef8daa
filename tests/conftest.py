"""Suite-wide settings: the summary line that counts tests of behaviour apart from doc checks."""

from __future__ import annotations


def pytest_terminal_summary(terminalreporter) -> None:
    passed = terminalreporter.stats.get("passed", [])
    doc = sum(1 for r in passed if "doc" in r.keywords)
    failed = len(terminalreporter.stats.get("failed", [])) + len(terminalreporter.stats.get("error", []))
    terminalreporter.write_line(f"passed: {len(passed) - doc} tests of behaviour, {doc} doc checks"
                                + (f"; {failed} failed" if failed else ""))
