"""Output files, written so that no reader ever sees one half-written.

Every file pzh writes (CSV traces, result.json, reports, figures, sweep tables, synthetic
recordings) goes to a temporary file in the target's folder and is renamed onto the target
(``os.replace``: atomic on one file system). An interruption leaves the old file or none,
and removes the temporary one.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def write_atomic(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it onto ``path``
    (its folder created if missing)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text(path: str | os.PathLike, text: str) -> Path:
    """``text`` to ``path``, atomically."""
    return write_atomic(path, lambda p: p.write_text(text))


def write_csv(df: Any, path: str | os.PathLike) -> Path:
    """A pandas DataFrame to ``path`` as CSV (no index, 9 significant digits), atomically."""
    return write_atomic(path, lambda p: df.to_csv(p, index=False, float_format="%.9g"))


def save_figure(fig: Any, path: str | os.PathLike, dpi: int = 110) -> Path:
    """A matplotlib figure to ``path``, atomically (the format from its suffix, PNG if none)."""
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    return write_atomic(path, lambda p: fig.savefig(p, dpi=dpi, format=fmt))
