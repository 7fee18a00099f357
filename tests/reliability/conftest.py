"""The reliability suite: its figures, printed at the end of the session (see reliability_summary)."""

from __future__ import annotations

from reliability_summary import FIGURES, table_lines


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not FIGURES:
        return
    terminalreporter.section("reliability: faults injected, ECU reactions, runs survived, frames lost")
    for line in table_lines():
        terminalreporter.write_line(line)
