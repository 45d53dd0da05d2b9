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

from pzh.errors import InputError

_UMASK = os.umask(0)
os.umask(_UMASK)  # (read once, at import, before any thread could create a file)


def write_atomic(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it onto ``path``
    (its folder created if missing)."""
    path = Path(path)
    if path.is_symlink():  # write through the link to its file; the link stays
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise OutputError(f"{path}: is a folder where pzh writes a file; move the folder away "
                          "or write elsewhere")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name[:64]}.", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_UMASK)  # as open() would make it (mkstemp makes 0600)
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


def user_cache(name: str) -> Path | None:
    """The folder ``name`` in the user's cache (``$PZH_CACHE``, default ``~/.cache/pzh``),
    created; None where it cannot be written (callers then keep their results in memory).
    Nothing pzh computes is ever cached inside the installed package."""
    d = Path(os.environ.get("PZH_CACHE", Path.home() / ".cache" / "pzh")) / name
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return d
    except OSError:
        return None


def numba_cache() -> None:
    """Point numba's on-disk caches (``cache=True``) at the user's cache, unless the user set
    ``NUMBA_CACHE_DIR``: by default numba writes them into ``__pycache__`` beside the source,
    that is inside the installed package. Called before the first ``numba.njit``; it sets the
    environment variable so that worker processes compile into the same folder."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    d = user_cache("numba") or Path(tempfile.gettempdir()) / f"pzh-numba-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(d)
    import numba.core.config

    numba.core.config.CACHE_DIR = str(d)  # numba read its environment at import


class OutputError(InputError):
    """An output that cannot be written; the message names it and the fix."""


def check_writable(path: str | os.PathLike, folder: bool = False, flag: str = "--out",
                   suffix: str | None = None) -> Path:
    """Fail before the work, not after it: ``path`` (a file, or with ``folder`` a folder
    to write into) can be made and written, and a file's name ends with ``suffix`` where one
    is given. Nothing is created: the nearest folder that exists must be writable (the
    writers make the folders below it)."""
    text = os.fspath(path)
    example = suffix or (".png" if flag == "--plot" else ".csv")
    if not text.strip():
        raise OutputError(f"{flag} '': give a {'folder' if folder else 'file'} name")
    if not folder and text.endswith(("/", os.sep)):
        raise OutputError(f"{flag} {text}: ends with a slash, so names a folder; give a file "
                          f"name, e.g. {text}result{example}")
    path = Path(path)
    if not folder and path.name in ("", ".", ".."):
        raise OutputError(f"{flag} {text}: names a folder; give a file name, e.g. "
                          f"{(path / ('result' + example)).as_posix()}")
    if not folder and suffix and path.suffix.lower() != suffix:
        raise OutputError(f"{flag} {text}: this output is a {suffix.lstrip('.').upper()} file; "
                          f"give a name ending {suffix}, e.g. {path.with_suffix(suffix)}")
    long = [part for part in path.parts if len(os.fsencode(part)) > 255]
    if long:
        raise OutputError(f"{flag} {str(path)[:60]}...: the name {long[0][:20]}... is longer "
                          "than 255 bytes, the limit of most file systems; give a shorter name")
    if path.is_symlink():  # the file written is the link's target
        try:
            path = Path(path).resolve(strict=False)
        except (RuntimeError, OSError):
            raise OutputError(f"{flag} {path}: a symbolic link that loops; give a file name "
                              "or a link to a file") from None
    where = path if folder else path.parent
    if not folder and path.is_dir():
        raise OutputError(f"{flag} {path}: is a folder; give a file name, e.g. "
                          f"{path / ('result' + (path.suffix or example))}")
    if folder and path.exists() and not path.is_dir():
        raise OutputError(f"{flag} {path}: is a file; give a folder, or move the file away")
    if not folder and flag == "--plot":
        import matplotlib.figure

        formats = matplotlib.figure.Figure().canvas.get_supported_filetypes()
        suffix = path.suffix.lstrip(".").lower()
        if suffix and suffix not in formats:
            raise OutputError(f"{flag} {path}: .{suffix} is not an image format matplotlib "
                              f"writes; use one of .png, .pdf, .svg (all: "
                              f"{', '.join(sorted(formats))})")
    while not where.exists() and where != where.parent:  # made by the writer, not here
        if where.is_symlink():
            raise OutputError(f"{flag} {path}: {where} is a broken symbolic link; give a "
                              "folder that exists or can be made")
        where = where.parent
    if not where.is_dir():
        raise OutputError(f"{flag} {path}: {where} is a file, not a folder; give a path "
                          "under a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".pzh-write-test.", dir=where)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{flag} {path}: cannot write in {where} ({exc.strerror or exc}); "
                          "give a folder you can write to") from None
    return path
