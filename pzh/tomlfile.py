"""TOML input files (rigs, experiment descriptions, fit and sweep specs, parameter files),
read the one way every loader uses.

The text is UTF-8, with or without the byte-order mark some Windows editors write (CSV
recordings with one are read too). A file that is not UTF-8, not TOML, missing or a folder is
refused in one line naming it, the line where the TOML parser stopped, and the fix.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pzh.errors import InputError


def toml_text(raw: bytes, source: str, error: type[InputError] = InputError) -> dict[str, Any]:
    """The TOML document in ``raw`` (bytes of a file named ``source`` in messages)."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise error(f"{source}: the file is UTF-16 text; save it as UTF-8")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise error(f"{source}: line {line}: not UTF-8 text (byte {raw[exc.start]:#04x}); "
                    "save the file as UTF-8") from None
    if "\x00" in text:
        raise error(f"{source}: a binary file, not TOML text; give the TOML file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML: {exc}; check the quoting and the brackets "
                    "there") from None


def read_toml(path: str | Path, error: type[InputError] = InputError,
              what: str = "TOML file") -> dict[str, Any]:
    """The TOML document in the file ``path``; ``what`` names it in messages."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a folder; give the {what}")
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot be read ({exc.strerror}); check its permissions") \
            from None
    return toml_text(raw, str(path), error)
