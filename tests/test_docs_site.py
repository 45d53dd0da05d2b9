"""The documentation site builds strictly, with the API reference of every public module and
the four notebooks executed with their figures; every image a committed page or report links
is in the repository."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
_CODE = re.compile(r"`[^`\n]*`")
_IMAGE = re.compile(r"!\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)"
                    r"|<img\s[^>]*?src=[\"']([^\"']+)[\"']", re.I)


def _pages() -> list[Path]:
    found = [*ROOT.glob("docs/**/*.md"), ROOT / "README.md",
             *ROOT.glob("identification/results/**/report.md"),
             *ROOT.glob("identification/results/**/*.report.md"),
             *ROOT.glob("measurements/**/README.md")]
    return sorted(set(found))


def image_links(text: str) -> list[str]:
    """The images a Markdown text links (code blocks and code spans are not links).

    >>> image_links('![a](x.png) `![b](y.png)` <img alt="c" src="z.png">')
    ['x.png', 'z.png']
    """
    text = _CODE.sub("", _FENCE.sub("", text))
    return [a or b for a, b in _IMAGE.findall(text)]


def _tracked() -> set[str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                             check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return set(out.decode().split("\0")) - {""}


def test_every_image_a_page_or_report_links_is_in_the_repository():
    tracked = _tracked()
    pages = _pages()
    assert ROOT / "identification/results/lab/report.md" in pages
    missing, seen = [], 0
    for page in pages:
        for link in image_links(page.read_text(encoding="utf-8")):
            if re.match(r"[a-z][a-z0-9+.-]*:", link, re.I):  # http:, data:, ...
                continue
            seen += 1
            target = (page.parent / link.split("#")[0]).resolve()
            rel = target.relative_to(ROOT).as_posix() if target.is_relative_to(ROOT) else None
            if rel not in tracked:
                missing.append(f"{page.relative_to(ROOT)}: {link}")
    assert seen >= 10  # the lab report's five traces, case II's four, the tour's figures
    assert not missing, "linked images not in git:\n" + "\n".join(missing)


def test_the_stored_notebooks_have_no_outputs():
    assert len(NOTEBOOKS) == 4
    for book in NOTEBOOKS:
        cells = json.loads(book.read_text(encoding="utf-8"))["cells"]
        stored = [c for c in cells if c["cell_type"] == "code"
                  and (c.get("outputs") or c.get("execution_count") is not None)]
        assert not stored, f"{book.name}: {len(stored)} code cell(s) stored with outputs"


def _public_modules() -> list[str]:
    """The modules of the README's layout table (its first column)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    names = [m for row in table.splitlines() if row.startswith("| `pzh.")
             for m in re.findall(r"`(pzh\.[a-z_.]+)`", row.split("|")[1])]
    assert len(names) >= 25, names
    return names


@pytest.mark.slow
def test_the_site_builds_strictly_with_the_api_and_the_executed_notebooks(tmp_path):
    site = tmp_path / "site"
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                          str(site)], cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, "mkdocs build --strict failed:\n" + run.stderr[-6000:]

    api = "\n".join(p.read_text(encoding="utf-8") for p in (ROOT / "docs/api").glob("*.md"))
    built = "\n".join(p.read_text(encoding="utf-8") for p in (site / "api").rglob("*.html"))
    for name in _public_modules():
        assert f"::: {name}\n" in api, f"{name} has no API reference page"
        assert re.search(rf'id="{re.escape(name)}[."]', built), f"{name}: nothing rendered"

    for book in NOTEBOOKS:
        page = site / "notebooks" / book.stem / "index.html"
        assert page.exists(), f"{book.name}: no page"
        html = page.read_text(encoding="utf-8")
        figures = re.findall(r"<img\s[^>]*src=\"(data:image/png;base64,[^\"]{100}|[^\"]+\.png)",
                             html)
        assert figures, f"{book.name}: the built page shows no figure"
        assert "Traceback" not in html, book.name
