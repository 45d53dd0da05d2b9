"""CSV files as data acquisition and spreadsheets write them: the encoding, the delimiter and
the decimal separator found (or taken from an experiment file's ``[csv]`` table), a leading
block of ``#`` metadata lines, and the named columns read as float64 with every doubtful
line refused by its number.

What is found is said in :attr:`CsvFormat.describe` (an experiment's conditioning report
carries it), so that a file read as latin-1 or with decimal commas is never a silent guess.
A file that is not text (a spreadsheet, a TDMS or MAT recording, an HDF5 file) is refused as
what its first bytes say it is (:func:`pzh.recordings.identify`), and a file whose last line
stops without a line end and short of the header's fields as truncated.
"""

from __future__ import annotations

import codecs
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pzh.errors import InputError
from pzh.recordings import identify

DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab"}
ENCODINGS = ("utf-8", "utf-8-sig", "utf-16", "latin-1")
"""The encodings csv.encoding states (UTF-16 without a byte-order mark is found, not stated)."""
NA_VALUES = ["", "nan", "NaN", "NA"]
SAMPLE = 1 << 16
"""Bytes read first to find the format; more, doubling, until the header and 50 data lines
are in (a header of thousands of columns is longer than this)."""
MAX_SAMPLE = 1 << 26
"""Bytes within which the header line must end (64 MiB)."""


class CsvError(InputError):
    """A CSV that cannot be read as it is; the message names the file, the line and the fix."""


@dataclass(frozen=True)
class CsvFormat:
    """How one CSV file is written: found by :func:`sniff`, or stated."""

    encoding: str
    delimiter: str
    decimal: str
    skip: int  # lines before the header (metadata and blank lines)
    header: tuple[str, ...]
    metadata: dict[str, str]
    stated: tuple[str, ...] = ()  # the fields given by the experiment file, not found

    def describe(self) -> str:
        how = {"encoding": self.encoding, "delimiter": DELIMITERS[self.delimiter],
               "decimal": repr(self.decimal)}
        return "CSV " + ", ".join(f"{k} {v}" + (" (stated)" if k in self.stated else "")
                                  for k, v in how.items())


def _readable(path: Path) -> Path:
    if not path.exists():
        raise CsvError(f"{path}: no such file; check 'csv' in the experiment description "
                       "(it is relative to the description's folder)")
    if path.is_dir():
        raise CsvError(f"{path}: is a folder; give the CSV file")
    if path.stat().st_size == 0:
        raise CsvError(f"{path}: the file is empty; export the recording again")
    return path


def _encoding(raw: bytes) -> str:
    """The encoding of a file that starts with ``raw``: its byte-order mark; UTF-16 without
    one where every second byte is NUL (ASCII text in UTF-16); else UTF-8 where the bytes
    decode as UTF-8, else latin-1 (every byte is a character there: a header with ``x_µm``
    from a Windows export)."""
    if raw.startswith(codecs.BOM_UTF8):
        return "utf-8-sig"
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        return "utf-16"
    bom_less = _utf16_without_bom(raw)
    if bom_less:
        return bom_less
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(raw) - 4:  # not a character cut at the end of the sample
            return "latin-1"
    return "utf-8"


def _utf16_without_bom(raw: bytes) -> str | None:
    """``"utf-16-le"`` or ``"utf-16-be"`` where the NUL bytes of the first 4 kB are the odd
    (even) ones of mostly-ASCII UTF-16 text, else None."""
    a = np.frombuffer(raw[:4096 - 4096 % 2][:len(raw) - len(raw) % 2], dtype=np.uint8)
    if a.size < 8:
        return None
    even, odd = (a[0::2] == 0).mean(), (a[1::2] == 0).mean()
    for enc, zeros, other in (("utf-16-le", odd, even), ("utf-16-be", even, odd)):
        if zeros > 0.9 and other < 0.05:
            try:
                raw[:a.size].decode(enc)
            except UnicodeDecodeError:
                continue
            return enc
    return None


def _not_text(path: Path, raw: bytes) -> None:
    """Refuses a file whose first bytes say it is not text, naming what it is."""
    if raw.startswith((codecs.BOM_UTF8, codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)) or \
            _utf16_without_bom(raw):
        return
    kind, words = identify(path, raw)
    fix = {
        "tdms": f"rename it to {path.stem}.tdms and name that in experiment.file",
        "tdms_index": f"name the .tdms file beside it ({path.stem}.tdms) in experiment.file",
        "mat5": f"rename it to {path.stem}.mat and name that in experiment.file",
        "mat73": f"rename it to {path.stem}.mat and name that in experiment.file",
        "hdf5": "it is not a MAT file either (no MATLAB header): export the signals as CSV",
        "xlsx": "export the sheet as CSV (Save As, CSV UTF-8) and name that file",
        "ods": "export the sheet as CSV and name that file",
        "xls": "export the sheet as CSV (Save As, CSV UTF-8) and name that file",
        "zip": "unpack it and name the CSV inside",
        "gzip": "decompress it (gunzip) and name the result",
    }.get(kind, "name the recording's CSV export (text, one line per sample)")
    if kind in ("text", "empty"):
        return
    if kind == "binary":
        n = min(len(raw), 4096)
        words = f"a binary file (NUL or control bytes in its first {n} bytes)"
    raise CsvError(f"{path}: {words}, not a CSV; {fix}")


def sniff(path: str | Path, encoding: str | None = None, delimiter: str | None = None,
          decimal: str | None = None) -> CsvFormat:
    """The format of the CSV at ``path``; what is given is taken as stated."""
    path = _readable(Path(path))
    given = {"encoding": encoding, "delimiter": delimiter, "decimal": decimal}
    size = path.stat().st_size
    with path.open("rb") as fh:
        raw = fh.read(SAMPLE)
        _not_text(path, raw)
        while True:  # the header line and 50 data lines, or the whole file
            eof = len(raw) >= size
            enc, lines = _sample_lines(path, raw, encoding, eof)
            skip = _metadata_lines(lines)
            if eof or (skip < len(lines) and len(lines) > skip + 50):
                break
            if len(raw) >= MAX_SAMPLE:
                raise CsvError(
                    f"{path}: no header line within the first {MAX_SAMPLE / 2**20:g} MiB (line "
                    f"{len(lines) + 1} has no line end there); a CSV is text with a line of "
                    "column names, then one line per sample")
            raw += fh.read(len(raw))
    _not_labview(path, lines)
    meta: dict[str, str] = {}
    for line in lines[:skip]:
        if line.startswith("#"):
            body = line[1:].strip()
            for sep in (":", "="):
                if sep in body:
                    k, v = body.split(sep, 1)
                    meta[k.strip()] = v.strip()
                    break
    if skip >= len(lines):
        what = f"only {skip} '#' metadata or blank line(s)" if skip else "no line"
        if not raw.endswith((b"\n", b"\r", b"\n\x00", b"\x00\n")):
            what += ", the last without a line end: truncated?"
        raise CsvError(f"{path}: the file has no header line and no data ({what}, "
                       f"{path.stat().st_size} bytes); a CSV needs a line of column names, "
                       "e.g. time_s,current_mA,x_um, then the data")
    head = lines[skip]
    if "\x00" in head:
        raise CsvError(f"{path}, line {skip + 1}: NUL characters in the header read as {enc}: "
                       "the file is UTF-16; set csv.encoding = \"utf-16\" (or drop it: "
                       "UTF-16 is found)")
    data = [ln for ln in lines[skip + 1:skip + 50] if ln.strip()]
    if delimiter is None:
        counts = {d: head.count(d) for d in DELIMITERS}
        delimiter = max(counts, key=lambda d: counts[d])
        if counts[delimiter] == 0:
            delimiter = ","  # one column
    elif delimiter not in DELIMITERS:
        raise CsvError(f"{path}: csv.delimiter = {delimiter!r}; use one of "
                       f"{', '.join(repr(d) for d in DELIMITERS)}")
    _one_separator(path, lines, skip, delimiter)
    if decimal is None:
        # a decimal comma: only where the delimiter is not a comma and a data field has one
        decimal = "." if delimiter == "," or not any(
            "," in f for ln in data for f in ln.split(delimiter)) else ","
    elif decimal not in (".", ","):
        raise CsvError(f"{path}: csv.decimal = {decimal!r}; use '.' or ','")
    if decimal == delimiter:
        raise CsvError(f"{path}: the decimal separator and the delimiter are both "
                       f"{delimiter!r}; set csv.delimiter and csv.decimal")
    header = tuple(c.strip().strip('"') for c in head.split(delimiter))
    stated = tuple(k for k, v in given.items() if v is not None)
    return CsvFormat(encoding=enc, delimiter=delimiter, decimal=decimal, skip=skip,
                     header=header, metadata=meta, stated=stated)


def _not_labview(path: Path, lines: list[str]) -> None:
    """Refuses a LabVIEW measurement file (``.lvm``): its first line is ``LabVIEW
    Measurement`` and a header block ending ``***End_of_Header***`` stands before the
    column names, which no CSV key skips."""
    if not lines or not lines[0].lstrip("\ufeff").startswith("LabVIEW Measurement"):
        return
    ends = [i + 1 for i, ln in enumerate(lines) if ln.strip().startswith("***End_of_Header***")]
    block = (f"a header block to line {ends[-1]} (the last ***End_of_Header***)" if ends else
             "a header block ending ***End_of_Header***")
    raise CsvError(f"{path}, line 1: a LabVIEW measurement file, with {block} before the "
                   "column names; export it without the header (Write To Measurement File: "
                   "Header \"No headers\"), or delete the lines up to the last "
                   "***End_of_Header***, or save the recording as TDMS")


def _one_separator(path: Path, lines: list[str], skip: int, delimiter: str) -> None:
    """Refuses a header and data rows written with different separators (a header of
    semicolons over comma-separated data, as a hand-edited header gives): the first data
    line splits into the header's fields on another delimiter, not on the header's."""
    n = lines[skip].count(delimiter) + 1
    j = next((k for k in range(skip + 1, len(lines)) if lines[k].strip()), None)
    if n < 2 or j is None or lines[j].count(delimiter) + 1 == n:
        return
    other = [d for d in DELIMITERS if d != delimiter and lines[j].count(d) + 1 == n]
    if not other:
        return
    d = other[0]
    names = DELIMITERS[delimiter], DELIMITERS[d]
    fixed = d.join(c.strip() for c in lines[skip].split(delimiter))
    raise CsvError(f"{path}, line {j + 1}: the header (line {skip + 1}) separates its {n} "
                   f"fields with {names[0]}s, the data rows with {names[1]}s: use one "
                   f"separator, e.g. write the header as {fixed!r} (or export the file again)")


def _sample_lines(path: Path, raw: bytes, encoding: str | None, eof: bool
                  ) -> tuple[str, list[str]]:
    """The encoding (stated, or found from ``raw``) and the whole lines of ``raw``."""
    enc = encoding or _encoding(raw)
    if encoding and encoding.replace("_", "-").lower() in ("utf-8", "utf8") and \
            raw.startswith(codecs.BOM_UTF8):
        enc = "utf-8-sig"  # UTF-8 with its byte-order mark: the same encoding
    found = _encoding(raw)
    if encoding and found.startswith("utf-16") != enc.startswith("utf-16"):
        is_ = "is UTF-16" if found.startswith("utf-16") else "is not UTF-16 (no byte-order " \
            "mark, no NUL bytes)"
        raise CsvError(f"{path}: csv.encoding = {encoding!r} but the file {is_}; drop "
                       "csv.encoding (the encoding is found) or state the right one")
    if enc.startswith("utf-16") and not eof:
        raw = raw[:len(raw) - len(raw) % 2]
    try:
        text = raw.decode(enc, errors="strict" if encoding else "replace")
    except UnicodeDecodeError as exc:
        if not eof and exc.start >= len(raw) - 4:  # a character cut at the sample's end
            text = raw[:exc.start].decode(enc)
        else:
            line = raw[:exc.start].count(b"\n") + 1
            raise CsvError(f"{path}, line {line}: byte {exc.start} is not {enc} "
                           f"({exc.reason}); set csv.encoding to the file's encoding (one of "
                           f"{', '.join(ENCODINGS)}), or drop it to have it found") from None
    except LookupError:
        raise CsvError(f"{path}: csv.encoding = {enc!r} is not an encoding; use one of "
                       f"{', '.join(ENCODINGS)}") from None
    lines = text.splitlines()
    if not eof and lines:
        lines = lines[:-1]  # the last line of the sample may be cut
    return enc, lines


def _metadata_lines(lines: list[str]) -> int:
    """How many lines before the header: ``#`` metadata and blank lines."""
    for i, line in enumerate(lines):
        if not (line.startswith("#") or not line.strip()):
            return i
    return len(lines)


def read_columns(path: str | Path, columns: list[str], fmt: CsvFormat | None = None
                 ) -> tuple[dict[str, np.ndarray], CsvFormat]:
    """The named columns of a CSV as float64, refusing anything doubtful: a missing or
    duplicated column (the file's columns and its delimiter named), a line with more or
    fewer fields than the header, text where a number belongs, an infinite value. NaN and
    empty cells are kept as NaN (the experiment's gap policy decides)."""
    path = _readable(Path(path))
    fmt = fmt or sniff(path)
    header = list(fmt.header)
    line0 = fmt.skip + 1  # the header's line number
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise CsvError(f"{path}, line {line0}: duplicated column name(s) {dup}; rename them so "
                       "every column is unique")
    missing = [c for c in columns if c not in header]
    if missing:
        hint = "fix [columns] in the experiment description, or state csv.delimiter"
        other = [d for d in DELIMITERS if d != fmt.delimiter
                 and all(c in [h.strip() for h in ",".join(header).split(d)] for c in columns)]
        if other:  # the columns are there, split on another delimiter
            hint = (f"the header splits into them on the {DELIMITERS[other[0]]}, not on the "
                    f"{DELIMITERS.get(fmt.delimiter, repr(fmt.delimiter))} the format uses: set "
                    f"csv.delimiter = {other[0]!r} or drop the key to let pzh find it")
        if fmt.encoding == "latin-1":
            try:
                utf8 = [c.encode("latin-1").decode("utf-8") for c in header]
            except (UnicodeEncodeError, UnicodeDecodeError):
                utf8 = header
            if utf8 != header:  # "x_Âµm": UTF-8 bytes read as latin-1
                hint = ("the header reads as UTF-8 (" + ", ".join(
                    repr(c) for c, h in zip(utf8, header, strict=True) if c != h)
                    + "): set csv.encoding = \"utf-8\" or drop it")
        raise CsvError(f"{path}, line {line0}: column(s) {missing} not found; the file has "
                       f"{header} ({fmt.describe()}); {hint}")
    _cut_last_line(path, fmt)
    opts = dict(skiprows=fmt.skip + 1, header=None, names=header, sep=fmt.delimiter,
                decimal=fmt.decimal, encoding=fmt.encoding, engine="c",
                na_values=NA_VALUES, keep_default_na=False, skip_blank_lines=True,
                index_col=False)
    try:
        df = pd.read_csv(path, usecols=columns, dtype=np.float64, **opts)
    except UnicodeDecodeError as exc:
        raise _not_encoded(path, fmt, exc) from None
    except (ValueError, TypeError):
        df = None
    except pd.errors.ParserError as exc:
        raise _ragged(path, fmt, exc) from None
    if df is None:  # find the first offending cell, with its line number
        try:
            raw = pd.read_csv(path, usecols=columns, dtype=str, **opts)
        except UnicodeDecodeError as exc:
            raise _not_encoded(path, fmt, exc) from None
        except pd.errors.ParserError as exc:
            raise _ragged(path, fmt, exc) from None
        for c in columns:
            s = raw[c].fillna("").str.strip()
            num = pd.to_numeric(s.str.replace(fmt.decimal, ".", regex=False)
                                .replace({"": "nan", "NA": "nan"}), errors="coerce")
            bad = num.isna() & ~s.isin(NA_VALUES)
            if bad.any():
                i = int(np.flatnonzero(bad.to_numpy())[0])
                raise CsvError(
                    f"{path}, line {line0 + 1 + i}, column {c!r}: {raw[c].iloc[i]!r} is not a "
                    f"number ({fmt.describe()}); use plain decimal numbers (e.g. 1.25e-3), or "
                    "state csv.decimal")
        raise CsvError(f"{path}: could not read columns {columns} as numbers")
    if len(df) == 0:
        raise CsvError(f"{path}: the file has a header but no data rows; export the "
                       "recording again, with its samples")
    _check_fields(path, fmt)
    out = {c: df[c].to_numpy(dtype=np.float64, copy=False) for c in columns}
    for c, v in out.items():
        inf = np.isinf(v)
        if inf.any():
            i = int(np.flatnonzero(inf)[0])
            raise CsvError(f"{path}, line {line0 + 1 + i}, column {c!r}: value is infinite or "
                           "too large for a float; check the export")
    return out, fmt


def _cut_last_line(path: Path, fmt: CsvFormat) -> None:
    """Refuses a file cut short: one whose last line has no line end and fewer fields than
    the header (a copy or a sync that stopped), by that line's number."""
    if fmt.encoding.startswith("utf-16"):
        return
    size = path.stat().st_size
    with path.open("rb") as fh:
        fh.seek(max(0, size - (1 << 16)))
        tail = fh.read()
    if tail.endswith((b"\n", b"\r")):
        return
    last = tail.rsplit(b"\n", 1)[-1]
    k = last.count(fmt.delimiter.encode()) + 1
    n = len(fmt.header)
    if k >= n or b"\n" not in tail and size > len(tail):
        return
    lines = 1
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 24), b""):
            lines += block.count(b"\n")
    if lines <= fmt.skip + 1:
        return  # the header itself (a file without data is said by the reader)
    raise CsvError(f"{path}, line {lines}: the file ends inside this line, with {k} of the "
                   f"header's {n} fields and no line end ({size} bytes): it is truncated; "
                   "copy it again from the acquisition computer, or delete the cut line")


def _not_encoded(path: Path, fmt: CsvFormat, exc: UnicodeDecodeError) -> CsvError:
    """Bytes past the part the encoding was found from that are not in it, by line."""
    dec = codecs.getincrementaldecoder(fmt.encoding)()
    line, at = 1, None
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            try:
                dec.decode(block)
            except UnicodeDecodeError as e:
                at = line + block.count(b"\n", 0, max(e.start, 0))
                break
            line += block.count(b"\n")
    where = f", line {at}" if at else ""
    return CsvError(f"{path}{where}: a byte that is not {fmt.encoding} ({exc.reason}); set "
                    "csv.encoding to the file's encoding (latin-1 reads any byte)")


def _ragged(path: Path, fmt: CsvFormat, exc: Exception) -> CsvError:
    """The parser's complaint as one line: pandas counts lines from the first it reads."""
    text = str(exc).strip()
    try:
        n = int(text.split(" line ")[1].split(",")[0])
        where = f", line {fmt.skip + n}"
    except (IndexError, ValueError):
        where = ""
    return CsvError(f"{path}{where}: {text.split('. ')[-1].rstrip('.')}; every line needs "
                    f"the header's {len(fmt.header)} fields ({fmt.describe()})")


def _check_fields(path: Path, fmt: CsvFormat, chunk: int = 1 << 22) -> None:
    """Every data line has exactly the header's fields: the C parser fills a short line with
    NaN and, with ``usecols``, ignores a long one. Counted on the bytes, 4 MB at a time, by
    the positions of the line ends and delimiters (a few MB of scratch, whatever the
    file's size); a UTF-16 file line by line."""
    n = len(fmt.header)
    first = fmt.skip + 2  # the first data line's number
    if fmt.encoding.startswith("utf-16"):
        with path.open("r", encoding=fmt.encoding, newline="") as fh:
            for i, line in enumerate(fh, start=1):
                k = line.count(fmt.delimiter) + 1
                if i >= first and line.strip() and k != n:
                    raise _field_count(path, i, k, fmt)
        return
    delim, line_no, rest = fmt.delimiter.encode()[0], 1, b""
    with path.open("rb") as fh:
        while True:
            block = fh.read(chunk)
            buf = rest + block
            if not buf:
                return
            a = np.frombuffer(buf, dtype=np.uint8)
            ends = np.flatnonzero(a == 10)
            if block:  # whole lines only; the rest waits for the next block
                if ends.size == 0:
                    rest = buf
                    continue
                cut = int(ends[-1]) + 1
            else:  # the last line may have no line end
                cut = a.size
                if not ends.size or ends[-1] != a.size - 1:
                    ends = np.append(ends, a.size)
            starts = np.concatenate([[0], ends[:-1] + 1])
            dpos = np.flatnonzero(a[:cut] == delim)
            fields = np.searchsorted(dpos, ends) - np.searchsorted(dpos, starts) + 1
            blank = (ends - starts) <= (a[np.maximum(ends - 1, 0)] == 13)  # "" or "\r"
            nums = line_no + np.arange(starts.size)
            bad = (nums >= first) & ~blank & (fields != n)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise _field_count(path, int(nums[k]), int(fields[k]), fmt)
            line_no += starts.size
            rest = buf[cut:]
            if not block:
                return


def _field_count(path: Path, line: int, k: int, fmt: CsvFormat) -> CsvError:
    n = len(fmt.header)
    return CsvError(f"{path}, line {line}: {k} fields where the header has {n} "
                    f"({fmt.describe()}); remove the extra field or fill the missing one (an "
                    "empty field is a gap)")


def time_quantum(path: str | Path, column: str, fmt: CsvFormat, rows: int = 2000) -> float:
    """The resolution the time stamps were printed with [in the file's unit]: a unit in the
    last digit of the largest of the last ``rows`` stamps at the most significant digits any
    of them shows (``%.10g`` of 123.4567891 is 1e-7, ``%.6f`` 1e-6). A uniform grid printed
    so varies its steps by up to twice this from their median."""
    if fmt.encoding.startswith("utf-16"):
        return 0.0  # (a seek into UTF-16 may split a character; its exports print %.6f)
    i = list(fmt.header).index(column)
    path = Path(path)
    with path.open("rb") as fh:
        size = fh.seek(0, 2)
        fh.seek(max(0, size - 64 * rows))
        tail = fh.read().decode(fmt.encoding, errors="replace").splitlines()[1:]
    digits, top = 0, 0.0
    for line in tail:
        fields = line.rstrip("\r\n").split(fmt.delimiter)
        if len(fields) <= i:
            continue
        s = fields[i].strip().replace(fmt.decimal, ".").lower()
        try:
            top = max(top, abs(float(s)))
        except ValueError:
            continue
        mant = s.partition("e")[0].lstrip("+-").replace(".", "").lstrip("0")
        digits = max(digits, len(mant))
    if top == 0.0 or digits == 0:
        return 0.0
    return 10.0 ** (np.floor(np.log10(top)) - digits + 1)
