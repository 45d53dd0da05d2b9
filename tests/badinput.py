"""The contract every generated bad input is held to, shared by the bad-input test files.

A case is input a user could write and pzh must refuse. ``pzh.cli.main`` must return 2 and
print exactly one line on stderr (warnings aside), ``pzh...: error: ...``, with no traceback,
naming where the problem is (one of the case's names: a flag, a file, a key) and saying what
to do (a word of ``FIX``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from pzh.cli import main

FIX = re.compile(r"\b(give|use|write|set|save|export|remove|check|run|choose|declare|"
                 r"must|should|need|needs|expected|only|e\.g\.|see|add|rename|map|make|"
                 r"cannot|is not|not a|no such|unknown|required|allowed|shorter|longer|"
                 r"got|between|inside|lie|at least|at most|in \[|fix|copy|empty|truncated)", re.I)


@dataclass(frozen=True)
class Case:
    entry: str  # the entry point, for the count per entry point
    argv: tuple[str, ...]
    names: tuple[str, ...]  # the message must name one of these (a flag, a file, a key)


def run(case: Case, capsys) -> tuple[int, str]:
    """Run one case through ``pzh.cli.main``: its exit code and its stderr."""
    try:
        rc = main(list(case.argv))
    except SystemExit as exc:  # argparse
        rc = exc.code if isinstance(exc.code, int) else 1
    return rc, capsys.readouterr().err


def problem(case: Case, rc: int, err: str) -> str | None:
    """What is wrong with how a case was refused, or None if it was refused as it must be."""
    lines = [line for line in err.splitlines() if line.strip()
             and not line.startswith("pzh: warning:")]
    if rc != 2:
        return f"exit code {rc}"
    if len(lines) != 1 or "Traceback" in err:
        return f"{len(lines)} lines"
    if not re.match(r"pzh[\w -]*: error: ", lines[0]):
        return "not a pzh error line"
    if not any(n in lines[0] for n in case.names):
        return f"names none of {case.names}"
    if not FIX.search(lines[0].split("error:", 1)[1]):
        return "says no fix"
    return None


def assert_refused(cases: list[Case], capsys) -> None:
    """Every case refused in one line, exit 2, naming its place and a fix."""
    bad = []
    for case in cases:
        rc, err = run(case, capsys)
        why = problem(case, rc, err)
        if why:
            first = (err.strip().splitlines() or [""])[0]
            bad.append(f"{case.entry}: {' '.join(case.argv)[-150:]}: {why}: {first[:200]}")
    assert not bad, f"{len(bad)} of {len(cases)} bad:\n" + "\n".join(bad[:60])
