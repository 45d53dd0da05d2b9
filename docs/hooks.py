"""MkDocs hooks of the pzh site (``mkdocs.yml``: ``hooks``).

- The four notebooks of ``notebooks/`` become pages under ``notebooks/`` without being
  copied into ``docs/``: mkdocs-jupyter executes them where they are stored (their working
  folder is ``notebooks/``, as when a user opens them), and the stored files keep no outputs.
- The committed fit reports (``identification/results/**/report.md`` and
  ``*.report.md``, with their trace figures) become pages under ``results/``, read where they
  are stored, so the site shows them as ``pzh fit`` and ``pzh report`` wrote them.
- The notebooks run in their short form (``PZH_FAST=1``, the form the tests run) unless
  ``PZH_FULL=1`` asks for the full studies, or ``PZH_FAST`` is set already. The kernels
  inherit the build's environment.
- The API reference renders the docstrings' reStructuredText roles and bare doctests as
  Markdown (``DocstringMarkup``, a griffe extension).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import griffe
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
RESULTS = ROOT / "identification" / "results"


def on_config(config):
    if os.environ.get("PZH_FULL") == "1":
        os.environ["PZH_FAST"] = "0"
    else:
        os.environ.setdefault("PZH_FAST", "1")
    return config


def _reports() -> list[Path]:
    return sorted([*RESULTS.rglob("report.md"), *RESULTS.glob("*.report.md"),
                   *RESULTS.rglob("*.png")])


@event_priority(100)  # before mkdocs-jupyter's on_files turns notebooks into pages
def on_files(files: Files, config) -> Files:
    def add(path: str, src_dir: Path) -> None:
        files.append(File(path, src_dir=str(src_dir), dest_dir=config["site_dir"],
                          use_directory_urls=config["use_directory_urls"]))

    for book in sorted(NOTEBOOKS.glob("*.ipynb")):
        add(f"notebooks/{book.name}", ROOT)
    for path in _reports():
        add(f"results/{path.relative_to(RESULTS).as_posix()}", RESULTS.parent)
    return files


_ROLE = re.compile(r":(?:py:)?(?:func|mod|class|meth|attr|data|obj|exc|const|math):"
                   r"`(~?)([^`]+)`")


def _role(m: re.Match) -> str:
    target = m.group(2).split(".")[-1] if m.group(1) else m.group(2)
    return f"`{target}`"


class DocstringMarkup(griffe.Extension):
    """Griffe extension (``mkdocs.yml``: mkdocstrings ``extensions``) for the docstrings'
    reStructuredText habits, so that they render as they read in the source:

    - a role (``:func:`pzh.x.f```, ``:class:`~pzh.x.C```, ``:math:`...```) becomes a code span
      of its target (``~`` keeps the last name);
    - doctests that stand outside an ``Examples`` section get one, from the first ``>>>``
      line on, so that they render as code (not as Markdown quotes and reference links) and
      are not read as items of the section before them (a numpy section runs to the next
      header).
    """

    def on_object(self, *, obj, **kwargs) -> None:
        doc = obj.docstring
        if doc is None or obj.is_alias:
            return
        lines = _ROLE.sub(_role, doc.value).split("\n")
        doc.value = "\n".join(_with_examples(lines))


def _with_examples(lines: list[str]) -> list[str]:
    for i, line in enumerate(lines):
        if line.strip().lower() == "examples" and i + 1 < len(lines) \
                and set(lines[i + 1].strip()) == {"-"}:
            return lines
        if line.startswith(">>>"):
            head = ["", "Examples", "--------"] if i and lines[i - 1].strip() else \
                ["Examples", "--------"]
            return lines[:i] + head + lines[i:]
    return lines
