"""JUnit XML for a suite (`hil suite --junit FILE`), from the suite's summary (summary.json's dict).

The layout is the one pytest's junitxml writes and Jenkins, GitLab and most CI read:

    <testsuites name=SUITE tests= failures= errors= skipped= time=>
      <testsuite name=SUITE tests= failures= errors= skipped= time= timestamp= hostname=>
        <properties> suite path, mode, description </properties>
        <testcase classname=SUITE name=CASE time=WALL_S>
          <properties> the case's params, profile, log </properties>
          <failure message="failed verdicts: ...">one line per failed verdict</failure>   FAIL
          <error message="...">the bench's error</error>                                  ERROR, ABORTED
          <skipped message="not run: ..."/>                                               NOT_RUN
          <system-out> metrics, log path </system-out>
        </testcase>

A case's <properties> are what pytest's `record_property` writes (its "xunit1" family);
CI that follows the strict xunit2 schema ignores them, the same facts are also in
<system-out>. Values, units and limits are written as `hil run` writes them (hil.format:
"motor_off_time = 20.54 ms, limits <= 25 ms"). Texts are stripped of characters XML 1.0 cannot carry.
"""

from __future__ import annotations

import platform
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

from hil.format import MISSING, NOT_MEASURED, quantity, verdict_line

_ILLEGAL_XML = re.compile("[^\u0009\u000a\u000d\u0020-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
_MESSAGE_BUDGET = 500  # characters of a failure/error message attribute (the element text has it all)


def _x(text: Any) -> str:
    return _ILLEGAL_XML.sub("?", str(text))


def _metric_line(name: str, value: Any, unit: str) -> str:
    text = quantity(value, unit)
    return f"{name} = {NOT_MEASURED if text == MISSING else text}"


def _short(text: str) -> str:
    first = text.splitlines()[0] if text else ""
    return first if len(first) <= _MESSAGE_BUDGET else first[:_MESSAGE_BUDGET] + "..."


def junit_tree(summary: dict[str, Any]) -> ET.ElementTree:
    """The JUnit document for a suite summary (the dict summary.json holds)."""
    suite = str(summary.get("suite", "suite"))
    cases = summary.get("cases", [])
    failures = sum(c["outcome"] == "FAIL" for c in cases)
    errors = sum(c["outcome"] in ("ERROR", "ABORTED") for c in cases)
    skipped = sum(c["outcome"] == "NOT_RUN" for c in cases)
    counts = {"tests": str(len(cases)), "failures": str(failures), "errors": str(errors), "skipped": str(skipped),
              "time": f"{float(summary.get('wall_s') or 0.0):.3f}"}
    root = ET.Element("testsuites", name=_x(suite), **counts)
    ts = ET.SubElement(root, "testsuite", name=_x(suite), **counts,
                       timestamp=_x(summary.get("started", "")), hostname=_x(platform.node()))
    props = ET.SubElement(ts, "properties")
    for k in ("suite_path", "mode", "description", "interrupted"):
        if summary.get(k) not in (None, ""):
            ET.SubElement(props, "property", name=k, value=_x(str(summary[k]).lower() if isinstance(summary[k], bool)
                                                              else summary[k]))
    for c in cases:
        tc = ET.SubElement(ts, "testcase", classname=_x(suite), name=_x(c["name"]),
                           time=f"{float(c.get('wall_s') or 0.0):.3f}")
        cp = ET.SubElement(tc, "properties")
        for k, v in (c.get("params") or {}).items():
            ET.SubElement(cp, "property", name=_x(k), value=_x(v))
        for k in ("profile_name", "actuator", "log"):
            if c.get(k):
                ET.SubElement(cp, "property", name=k, value=_x(c[k]))
        outcome, error = c["outcome"], c.get("error") or ""
        if outcome == "FAIL":
            failed = [verdict_line(v) for v in c.get("verdicts") or [] if v.get("passed") is False]
            message = error or ("failed verdicts: " + "; ".join(failed))
            el = ET.SubElement(tc, "failure", message=_x(_short(message)), type="verdict")
            el.text = _x("\n".join(failed) if failed else message)
        elif outcome in ("ERROR", "ABORTED"):
            message = error or f"{outcome.lower()} (exit code {c.get('exit_code')})"
            el = ET.SubElement(tc, "error", message=_x(_short(message)), type=outcome.lower())
            el.text = _x(f"{outcome}, exit code {c.get('exit_code')}\n{message}")
        elif outcome == "NOT_RUN":
            ET.SubElement(tc, "skipped", message=_x(_short(error or "not run")), type="not_run")
        out = [f"outcome: {outcome}", f"overrides: {' '.join(c.get('overrides') or []) or '-'}"]
        if c.get("log"):
            out.append(f"log: {c['log']}")
        units = c.get("units") or {}
        out += [_metric_line(name, value, units.get(name, "")) for name, value in (c.get("metrics") or {}).items()]
        ET.SubElement(tc, "system-out").text = _x("\n".join(out))
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(path: str | Path, summary: dict[str, Any]) -> Path:
    """Write the JUnit XML of a suite summary to path (folders made); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    junit_tree(summary).write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(path)
    return path


__all__ = ["junit_tree", "write_junit"]
