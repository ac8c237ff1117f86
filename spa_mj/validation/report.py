"""The results of validation units as a table (stdout), JUnit XML and a Markdown summary.

Each row is one unit (``FILE::case[engine]`` or ``FILE::case[agree]``): PASS
or FAIL, the time it took (s) and one line of detail (the first failed check,
or how many checks held). The JUnit XML has one ``<testcase>`` per unit, a
``<failure>`` holding the failure report (the failed checks, the results
folder, the status line) and the results folder in ``<system-out>``; CI
systems (GitHub, GitLab, Jenkins) read it as they read pytest's
``--junitxml``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

__all__ = ["Row", "table", "junit_xml", "markdown", "totals"]


@dataclass
class Row:
    """One unit's line: ``test`` (``FILE::case[engine]``), ``suite`` (the file), the outcome, seconds."""

    test: str
    suite: str
    outcome: object
    seconds: float


def totals(rows) -> tuple[int, int]:
    """(passed, failed)."""
    passed = sum(1 for r in rows if r.outcome.passed)
    return passed, len(rows) - passed


def table(rows) -> str:
    """The pass/fail table, each failure's report under it, and the totals line."""
    width = max([len(r.test) for r in rows] + [4])
    lines = [f"{'result':<6}  {'test':<{width}}  {'time':>7}  detail"]
    for r in rows:
        mark = "PASS" if r.outcome.passed else "FAIL"
        lines.append(f"{mark:<6}  {r.test:<{width}}  {r.seconds:6.1f}s  {r.outcome.summary()}")
    for r in rows:
        if not r.outcome.passed:
            lines.append("")
            lines.append(f"FAIL {r.test}")
            lines += [f"    {text}" for text in r.outcome.report_lines()]
    passed, failed = totals(rows)
    lines.append("")
    lines.append(f"{passed} passed, {failed} failed")
    return "\n".join(lines) + "\n"


def junit_xml(rows, name: str = "spa-mj check") -> str:
    """JUnit XML: one ``<testsuite>`` per validation file, one ``<testcase>`` per unit."""
    root = ET.Element("testsuites", name=name)
    suites: dict[str, list] = {}
    for r in rows:
        suites.setdefault(r.suite, []).append(r)
    for suite, members in suites.items():
        passed, failed = totals(members)
        s = ET.SubElement(root, "testsuite", name=suite, tests=str(len(members)), failures=str(failed),
                          errors="0", skipped="0", time=f"{sum(r.seconds for r in members):.3f}")
        for r in members:
            tc = ET.SubElement(s, "testcase", classname=suite, name=r.test.split("::", 1)[-1],
                               time=f"{r.seconds:.3f}")
            if not r.outcome.passed:
                f = ET.SubElement(tc, "failure", message=r.outcome.summary())
                f.text = "\n".join(r.outcome.report_lines())
            if r.outcome.folder is not None:
                ET.SubElement(tc, "system-out").text = f"results: {r.outcome.folder}"
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def markdown(rows, title: str = "Validation") -> str:
    """A Markdown summary for a CI job page: the totals, a table, the failures' reports."""
    passed, failed = totals(rows)
    lines = [f"## {title}: {passed} passed, {failed} failed", "", "| result | test | time (s) | detail |",
             "|---|---|---|---|"]
    for r in rows:
        mark = "pass" if r.outcome.passed else "**FAIL**"
        lines.append(f"| {mark} | `{_cell(r.test)}` | {r.seconds:.1f} | {_cell(r.outcome.summary())} |")
    bad = [r for r in rows if not r.outcome.passed]
    if bad:
        lines += ["", "### Failures"]
        for r in bad:
            lines += ["", f"`{_cell(r.test)}`", "", "```", *r.outcome.report_lines(), "```"]
    return "\n".join(lines) + "\n"
