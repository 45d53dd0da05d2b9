"""Recordings in the formats lab software writes besides CSV: LabVIEW TDMS (npTDMS) and
MATLAB ``.mat`` files (scipy for v4-v7, h5py for v7.3, which is HDF5).

An experiment file maps roles to them with the same ``[columns]`` table as for a CSV: the
``column`` is a TDMS channel (in ``group``, or the only group that has a channel of that
name) or a MAT variable (a vector). A TDMS recording needs no time channel: without a
``time`` role the time base is the displacement channel's ``wf_increment`` (and
``wf_start_offset``), the waveform properties LabVIEW's DAQmx writes. A MAT recording names
its time vector. File properties (TDMS) and scalar or text variables (MAT) are the
recording's metadata, as a CSV's ``#`` header lines are.

Before a reader is given a file, its first bytes say what it is (:func:`identify`): a file
of another format is refused as what it is (a spreadsheet, an HDF5 file that is not a MAT
file, a TDMS file named ``.csv``), and the segments of a TDMS file and the data elements of
a MAT v5 file are walked so that a file cut short is refused as truncated, with the bytes
it has and the bytes its own headers declare, rather than read in part.
"""

from __future__ import annotations

import re
import struct
import zipfile
from collections.abc import Collection
from pathlib import Path

import numpy as np

from pzh.errors import InputError

TIME_FROM_WAVEFORM = "(wf_increment)"
"""The column name under which a TDMS channel's waveform time base is returned."""


class RecordingError(InputError):
    """A recording that cannot be read as mapped; the message names the file and channel."""


HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
MAT5_TEXT = b"MATLAB 5.0 MAT-file"
MAT73_TEXT = b"MATLAB 7.3 MAT-file"


def _hdf5_at(head: bytes) -> int | None:
    """Where the HDF5 signature is (at 0, 512, 1024, ... bytes: a user block before it)."""
    at = 0
    while at + 8 <= len(head):
        if head[at:at + 8] == HDF5_SIGNATURE:
            return at
        at = 512 if at == 0 else 2 * at
    return None


def identify(path: Path, head: bytes | None = None) -> tuple[str, str]:
    """What the file at ``path`` is by its first bytes: ``(kind, words)``, ``kind`` one of
    ``"empty"``, ``"tdms"``, ``"tdms_index"``, ``"mat5"``, ``"mat73"``, ``"hdf5"``,
    ``"xlsx"``, ``"ods"``, ``"zip"``, ``"xls"``, ``"gzip"``, ``"other-binary"`` (a format
    named in ``words``), ``"binary"`` (NUL bytes, or over 1 % control bytes, in the first
    4 kB: no known format, or UTF-16 text without a byte-order mark) or ``"text"`` (a
    MAT v4 file, which has no signature, is one of the last two)."""
    if head is None:
        with path.open("rb") as fh:
            head = fh.read(1 << 16)
    if not head:
        return "empty", "an empty file (0 bytes)"
    for magic, kind in ((b"TDSm", "tdms"), (MAT5_TEXT, "mat5"), (MAT73_TEXT, "mat73")):
        if len(head) < len(magic) and magic.startswith(head):
            return kind, f"the first {len(head)} bytes of a file"  # (its reader says: cut)
    if head.startswith(b"TDSm"):
        return "tdms", "a LabVIEW TDMS file"
    if head.startswith(b"TDSh"):
        return "tdms_index", "a TDMS index file (.tdms_index), not the recording"
    if head.startswith(MAT73_TEXT):
        return "mat73", "a MATLAB v7.3 MAT file"
    if head.startswith(MAT5_TEXT):
        return "mat5", "a MATLAB MAT file"
    if _hdf5_at(head) is not None:
        return "hdf5", "an HDF5 file"
    if head.startswith(b"PK\x03\x04"):
        try:
            with zipfile.ZipFile(path) as z:
                names = " ".join(z.namelist())
        except (zipfile.BadZipFile, OSError, EOFError):
            names = head.decode("latin-1")
        if "xl/" in names:
            return "xlsx", "an Excel workbook (.xlsx)"
        if "opendocument.spreadsheet" in names or "content.xml" in names:
            return "ods", "an OpenDocument spreadsheet (.ods)"
        return "zip", "a zip archive"
    if head.startswith(b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1"):
        return "xls", "an Excel 97-2003 workbook (.xls, an OLE2 file)"
    if head.startswith(b"\x1f\x8b"):
        return "gzip", "a gzip-compressed file"
    for magic, words in ((b"%PDF", "a PDF document"), (b"PAR1", "a Parquet file"),
                         (b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
                         (b"\x93NUMPY", "a NumPy .npy file"), (b"7z\xbc\xaf", "a 7-zip archive"),
                         (b"SQLite format 3", "an SQLite database")):
        if head.startswith(magic):
            return "other-binary", words
    sample = head[:4096]
    control = sum(b < 32 and b not in (9, 10, 12, 13, 26) for b in sample)
    if b"\x00" in sample or control > 0.01 * len(sample):  # (a DOS end-of-file ^Z is text)
        return "binary", "a binary file"
    return "text", "a text file"


def _refuse_other(path: Path, kind: str, words: str, expected: str) -> RecordingError:
    """The refusal of a file that is not the ``expected`` format, saying what it is."""
    fix = {
        "empty": "copy the recording again from the acquisition computer",
        "tdms": f"rename it to {path.stem}.tdms and name that in experiment.file",
        "tdms_index": f"name the .tdms file beside it ({path.stem}.tdms) in experiment.file",
        "mat5": f"rename it to {path.stem}.mat and name that in experiment.file",
        "mat73": f"rename it to {path.stem}.mat and name that in experiment.file",
        "hdf5": "export the signals as CSV (experiment.csv), or save them from MATLAB as a "
                ".mat file",
        "xlsx": "export the sheet as CSV (Save As, CSV UTF-8) and name that in experiment.csv",
        "ods": "export the sheet as CSV and name that in experiment.csv",
        "xls": "export the sheet as CSV (Save As, CSV UTF-8) and name that in experiment.csv",
        "gzip": "decompress it (gunzip) and name the result",
        "text": f"name it in experiment.csv (as {path.stem}.csv) if it is a CSV",
    }.get(kind, "name the recording itself (a .csv, .tdms or .mat file)")
    return RecordingError(f"{path}: {words}, not {expected}; {fix}")


FORMAT_OF = {"tdms": "tdms", "mat5": "mat", "mat73": "mat"}
"""The reader each signature of :func:`identify` needs (a CSV has none: it is text)."""


def check_kind(path: Path, expected: str) -> None:
    """Refuses a TDMS or MAT file that is named for another format (``expected``, one of
    ``"csv"``, ``"tdms"``, ``"mat"``, from its suffix: a TDMS file named ``.dat`` would be
    read as CSV): its first bytes say what it is, and the suffix may not overrule them. The
    refusal says what it is and the name to give it. Other contents are left to the reader
    of ``expected``, which refuses them as what they are."""
    kind, words = identify(path)
    actual = FORMAT_OF.get(kind)
    if actual is None or actual == expected:
        return
    if expected == "csv":
        what = "a CSV" + ("" if path.suffix.lower() == ".csv" else
                          " (a name not ending .tdms or .mat is read as CSV)")
    else:
        what = {"tdms": "a TDMS file", "mat": "a MAT file"}[expected]
    raise _refuse_other(path, kind, words, what)


def _check_tdms_segments(path: Path) -> None:
    """Refuses a TDMS file cut short: each segment's 28-byte lead-in says how long the
    segment is; one that runs past the file's end is truncated (a segment whose length is
    unknown, 0xFFFFFFFFFFFFFFFF, was being written when LabVIEW stopped: npTDMS reads it to
    the end of the file)."""
    size = path.stat().st_size
    pos = 0
    with path.open("rb") as fh:
        while pos < size:
            fh.seek(pos)
            lead = fh.read(28)
            if len(lead) < 28:
                raise RecordingError(
                    f"{path}: a TDMS file truncated: it ends {len(lead)} bytes into the "
                    f"28-byte lead-in of the segment at byte {pos} ({size} bytes read); copy "
                    "the recording again from the acquisition computer")
            if lead[:4] != b"TDSm":
                raise RecordingError(
                    f"{path}: a damaged TDMS file: no segment starts at byte {pos} (found "
                    f"{lead[:4]!r}, not b'TDSm'; {size} bytes); copy the recording again")
            toc = struct.unpack("<I", lead[4:8])[0]
            e = ">" if toc & (1 << 6) else "<"
            nxt = struct.unpack(e + "Q", lead[12:20])[0]
            if nxt == 0xFFFFFFFFFFFFFFFF:
                return  # the last segment, of unknown length
            end = pos + 28 + nxt
            if end > size:
                raise RecordingError(
                    f"{path}: a TDMS file truncated: it has {size} of the {end} bytes its "
                    f"segment at byte {pos} declares; copy the recording again from the "
                    "acquisition computer")
            pos = end


def _check_mat5_elements(path: Path) -> None:
    """Refuses a MAT v5 file cut short: the 128-byte header, then data elements of which
    each tag says how many bytes follow."""
    size = path.stat().st_size
    with path.open("rb") as fh:
        head = fh.read(128)
        if len(head) < 128:
            raise RecordingError(
                f"{path}: a MAT file truncated: {size} bytes, less than its 128-byte header; "
                "copy the recording again from the computer that saved it")
        order = head[126:128]
        if order not in (b"IM", b"MI"):
            raise RecordingError(f"{path}: a damaged MAT file: its header has no byte-order "
                                 f"mark (bytes 126-127 are {order!r}); save it again")
        e = "<" if order == b"IM" else ">"
        pos = 128
        while pos < size:
            fh.seek(pos)
            tag = fh.read(8)
            if len(tag) < 8:
                raise RecordingError(
                    f"{path}: a MAT file truncated: it ends {len(tag)} bytes into the tag "
                    f"of the data element at byte {pos} ({size} bytes read); copy the "
                    "recording again")
            mdtype, nbytes = struct.unpack(e + "II", tag)
            if mdtype >> 16:  # a small data element: its 4 bytes in the tag
                pos += 8
                continue
            end = pos + 8 + nbytes
            if end > size:
                raise RecordingError(
                    f"{path}: a MAT file truncated: it has {size} of the {end} bytes its "
                    f"data element at byte {pos} declares; copy the recording again from the "
                    "computer that saved it")
            pos = end


UNIT_WORDS = {"volt": "V", "volts": "V", "amp": "A", "amps": "A", "ampere": "A",
              "amperes": "A", "second": "s", "seconds": "s", "sec": "s", "meter": "m",
              "meters": "m", "metre": "m", "metres": "m", "coulomb": "C", "coulombs": "C",
              "pascal": "Pa", "pascals": "Pa", "hertz": "Hz"}
"""Unit names as LabVIEW DAQmx writes them (``Volts``, ``Amps``) and their symbols."""

_BRACKETED = re.compile(r"[\[(]\s*([^\[\]()]+?)\s*[\])]\s*$")


def unit_in_name(name: str) -> str | None:
    """The unit a column's name states in brackets at its end: ``"x [mm]"``, ``"I (mA)"``
    (a suffix such as ``_um`` is part of a name, not a statement)."""
    m = _BRACKETED.search(name)
    return m[1] if m else None


def stated_units(path: Path, kind: str, columns: dict[str, tuple[str, str | None]]
                 ) -> dict[str, str]:
    """The units the recording states for the mapped columns (``columns``: name ->
    (channel or column, group)), by name; names it states none for are left out. A TDMS
    channel's ``unit_string`` property (its metadata only is read); a MAT file's text
    variable ``<name>_unit`` or ``<name>_units``; a CSV column's bracketed unit
    (:func:`unit_in_name`). A file that cannot be read states nothing here (its reader
    says why); a MAT unit variable that is not text is refused."""
    out: dict[str, str] = {}
    not_text = ""
    try:
        if kind == "tdms":
            from nptdms import TdmsFile

            if identify(path)[0] != "tdms":
                return {}
            _check_tdms_segments(path)
            groups = {g.name: g for g in TdmsFile.read_metadata(path).groups()}
            for name, (channel, group) in columns.items():
                found = [g for n, g in groups.items() if group in (None, n) and channel in g]
                if len(found) == 1:
                    unit = str(found[0][channel].properties.get("unit_string", "")).strip()
                    if unit:
                        out[name] = unit
        elif kind == "mat":
            variables = _mat_variables(path, [f"{c}_{u}" for c, _ in columns.values()
                                              for u in ("unit", "units")])
            for name, (channel, _) in columns.items():
                for k in (f"{channel}_unit", f"{channel}_units"):
                    a = np.asarray(variables.get(k, ""))
                    if a.dtype.kind not in "US":
                        not_text = (f"{path}: variable {k!r} is {a.dtype} {a.reshape(-1)[:3]}, "
                                    f"not text: the unit of {channel!r} must be text, e.g. "
                                    f"{k} = 'um'; save it as a char array, or remove it")
                        break
                    if a.size and str(a.reshape(-1)[0]).strip():
                        out[name] = str(a.reshape(-1)[0]).strip()
                        break
                if not_text:
                    break
        else:
            for name, (column, _) in columns.items():
                unit = unit_in_name(column)
                if unit:
                    out[name] = unit
    except (RecordingError, OSError):
        return {}
    if not_text:
        raise RecordingError(not_text)
    return out


def resolve_unit(path: Path, column: str, declared: str | None, stated: str | None,
                 dimension: str, key: str) -> str | None:
    """The unit to read ``column`` in: the declared one (the experiment file's ``key``), or
    the file's ``stated`` one where none is declared. Where both are given they must be one
    unit (``um`` and ``µm`` are); a different scale (``mm`` stated, ``um`` declared: a
    factor 1000) or dimension is refused, naming both and the fix, because the numbers
    were written in one of them and pzh cannot tell which is wrong. A stated unit of
    another dimension than the role's is refused where none is declared."""
    from pzh.units import UnitError, parse_quantity, registry

    if stated is None or not stated.strip():
        return declared
    text = UNIT_WORDS.get(stated.strip().lower(), stated.strip())
    try:
        s_factor = parse_quantity(f"1 {text}", dimension, key)
    except UnitError:
        try:
            registry().parse_units(text)
        except Exception:  # pint raises UndefinedUnitError, DefinitionSyntaxError, ...
            if declared is not None:
                return declared  # a name pzh does not know ("Custom"): the declared unit
            raise RecordingError(
                f"{path}: column {column!r}: the file states its unit as {stated!r}, which "
                f"pzh does not know; give it as {key}, e.g. \"um\" or \"mA\"") from None
        raise RecordingError(
            f"{path}: column {column!r}: the file states its unit as {stated!r}, not a "
            f"{dimension}; map a {dimension} channel to this role (fix [columns])") from None
    if declared is None:
        return text
    try:
        d_factor = parse_quantity(f"1 {declared}", dimension, key)
    except UnitError:
        return declared  # (the experiment's own check says what is wrong with it)
    if not np.isclose(d_factor, s_factor, rtol=1e-9, atol=0.0):
        ratio = s_factor / d_factor
        raise RecordingError(
            f"{path}: column {column!r}: the file states its unit as {stated!r} but {key} = "
            f"{declared!r} (a factor {ratio:.6g}); set {key} = \"{text}\" (the file's), "
            "or drop it to use the file's, or correct the file's unit if it is the wrong one")
    return declared


def _signal(path: Path, name: str, v: np.ndarray, logic: Collection[str], what: str
            ) -> np.ndarray:
    """A mapped signal as float64. Logical (true/false) data are accepted only for the
    names in ``logic`` (valve commands, read as 0 and 1 V; their levels are checked later);
    a logical displacement or current was not measured and is refused (``what``: "channel"
    or "variable")."""
    if v.dtype == np.bool_ and name not in logic:
        raise RecordingError(
            f"{path}: {what} {name!r} holds logical (true/false) values, not a measured "
            f"signal; map the {what} of the measured numbers (only valve commands may be "
            "logical)")
    return np.asarray(v, dtype=np.float64)


def read_tdms(path: Path, columns: dict[str, tuple[str, str | None]], time_from: str | None,
              logic: Collection[str] = ()) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The mapped channels of a TDMS file by column name (``columns``: name -> (channel,
    group)), and its metadata; with ``time_from`` (a column name) the time base of that
    channel's waveform properties under :data:`TIME_FROM_WAVEFORM`. Mapped channels must
    share one sample rate (their ``wf_increment``); ``logic`` names the columns that may be
    boolean channels (valve commands)."""
    from nptdms import TdmsFile

    kind, words = identify(path)
    if kind != "tdms":
        raise _refuse_other(path, kind, words, "a TDMS file")
    _check_tdms_segments(path)
    try:
        f = TdmsFile.read(path)
    except Exception as exc:  # npTDMS raises ValueError, KeyError, struct.error, ...
        raise RecordingError(f"{path}: a damaged TDMS file ({_one_line(exc)}); copy the "
                             "recording again from the acquisition computer") from None
    groups = {g.name: g for g in f.groups()}
    if not any(g.channels() for g in groups.values()):
        raise RecordingError(f"{path}: the TDMS file holds no channels "
                             f"({path.stat().st_size} bytes, groups {sorted(groups)}); it was "
                             "saved before any data was acquired, or is not the recording")
    out: dict[str, np.ndarray] = {}
    channels = {}
    for name, (channel, group) in columns.items():
        if group is not None:
            if group not in groups:
                raise RecordingError(f"{path}: no group {group!r}; the file has "
                                     f"{sorted(groups)}")
            found = [groups[group]] if channel in groups[group] else []
        else:
            found = [g for g in groups.values() if channel in g]
        if not found:
            have = sorted(f"{g}/{c.name}" for g in groups for c in groups[g].channels())
            raise RecordingError(f"{path}: no channel {channel!r}"
                                 + (f" in group {group!r}" if group else "")
                                 + f"; the file has {have}; fix [columns]")
        if len(found) > 1:
            raise RecordingError(f"{path}: channel {channel!r} is in groups "
                                 f"{[g.name for g in found]}; name one with group = \"...\"")
        ch = found[0][channel]
        channels[name] = ch
        out[name] = _signal(path, name, np.asarray(ch[:]), logic, "channel")
    sizes = {n: v.size for n, v in out.items()}
    if len(set(sizes.values())) > 1:
        raise RecordingError(f"{path}: the mapped channels differ in length {sizes}; map "
                             "channels of one acquisition")
    steps = {}
    for name, ch in channels.items():
        try:
            steps[name] = float(ch.properties["wf_increment"])
        except (KeyError, TypeError, ValueError):
            continue
    if steps and max(steps.values()) > min(steps.values()) * (1.0 + 1e-6):
        said = ", ".join(f"{n!r} {v:.6g} s" for n, v in steps.items())
        raise RecordingError(f"{path}: the mapped channels were sampled at different rates "
                             f"(wf_increment: {said}); map channels of one acquisition rate, "
                             "or resample them to one rate before saving")
    if time_from is not None:
        props = channels[time_from].properties
        if "wf_increment" not in props:
            raise RecordingError(f"{path}: channel {columns[time_from][0]!r} has no "
                                 "wf_increment property; map a time channel as columns.time")
        dt = float(props["wf_increment"])
        if not (np.isfinite(dt) and dt >= 1e-12):
            raise RecordingError(f"{path}: wf_increment = {dt!r} of channel "
                                 f"{columns[time_from][0]!r}: give the sample interval in s "
                                 "(at least 1e-12)")
        t0 = float(props.get("wf_start_offset", 0.0))
        out[TIME_FROM_WAVEFORM] = t0 + dt * np.arange(out[time_from].size)
    meta = {str(k): str(v) for k, v in f.properties.items()}
    return out, meta


def read_mat(path: Path, names: list[str], logic: Collection[str] = ()
             ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The named vectors of a MAT file (v4-v7 by scipy, v7.3 by h5py) and its scalar or
    text variables as metadata. MATLAB's logical arrays are read as booleans; ``logic``
    names the vectors that may be logical (valve commands)."""
    variables = _mat_variables(path)
    if not variables:
        raise RecordingError(f"{path}: the MAT file holds no variables "
                             f"({path.stat().st_size} bytes); it was saved empty, or cut "
                             "after its header: save it again")
    out = {}
    for name in names:
        if name not in variables:
            have = sorted(k for k, v in variables.items() if np.asarray(v).size > 1
                          and np.asarray(v).dtype.names is None and np.asarray(v).dtype != object)
            structs = sorted(k for k, v in variables.items()
                             if np.asarray(v).dtype.names is not None
                             or np.asarray(v).dtype == object)
            if not have and structs:
                raise RecordingError(
                    f"{path}: no variable {name!r}: the vectors are inside the struct "
                    f"{structs[0]!r} (or a cell), which [columns] cannot reach; save them as "
                    f"top-level variables (in MATLAB: s = {structs[0]}; save(file, '-struct', "
                    "'s')) or export a CSV")
            raise RecordingError(f"{path}: no variable {name!r}; the file's vectors are {have}; "
                                 "fix [columns]")
        v = np.asarray(variables[name])
        if v.ndim > 2 or (v.ndim == 2 and min(v.shape) != 1) or not (np.issubdtype(
                v.dtype, np.number) or v.dtype == np.bool_):
            raise RecordingError(f"{path}: variable {name!r} is {v.dtype} of shape {v.shape}; "
                                 "map a numeric vector (one column or row)")
        if np.iscomplexobj(v):
            raise RecordingError(f"{path}: variable {name!r} holds complex numbers; map a real "
                                 "vector (save the measured signal, not its transform)")
        out[name] = _signal(path, name, v.reshape(-1), logic, "variable")
    sizes = {n: v.size for n, v in out.items()}
    if len(set(sizes.values())) > 1:
        raise RecordingError(f"{path}: the mapped variables differ in length {sizes}; map "
                             "vectors of one acquisition")
    meta = {}
    for k, v in variables.items():
        a = np.asarray(v)
        if a.dtype.kind in "US":
            meta[k] = str(a.reshape(-1)[0]) if a.size else ""
        elif a.size == 1 and np.issubdtype(a.dtype, np.number):
            meta[k] = f"{a.reshape(-1)[0]:g}"
    return out, meta


def mat_group_refusal(src: Path, path: Path, role: str, group: object) -> str:
    """The refusal of ``group`` in the column mapping of ``role`` for a MAT recording: a MAT
    file's variables are top level (``group`` is a TDMS key); where the file has a struct
    of that name, its fields must be saved as top-level variables."""
    msg = (f"{src}: columns.{role}.group = {group!r}: a MAT file's variables are top level "
           "and group is a TDMS key; remove it from the mapping")
    structs: list[str] = []
    try:
        if path.is_file() and identify(path)[0] == "mat73":  # (a struct is an HDF5 group)
            import h5py

            with h5py.File(path, "r") as f:
                structs = [k for k, v in f.items() if isinstance(v, h5py.Group)]
        elif path.is_file():
            structs = [k for k, v in _mat_variables(path).items()
                       if np.asarray(v).dtype.names is not None or np.asarray(v).dtype == object]
    except (RecordingError, OSError, ValueError):
        structs = []
    if str(group) in structs:
        msg += (f"; {path.name} has a struct {str(group)!r}, whose fields [columns] cannot "
                f"reach: save them as top-level variables (in MATLAB: s = {group}; "
                "save(file, '-struct', 's'))")
    return msg


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def _mat_variables(path: Path, only: list[str] | None = None) -> dict[str, np.ndarray]:
    """The variables of a MAT file by name (``only``: those of these names, the rest not
    read)."""
    import h5py
    import scipy.io

    kind, words = identify(path)
    if kind == "hdf5":
        raise RecordingError(
            f"{path}: an HDF5 file that is not a MAT file (no 'MATLAB 7.3 MAT-file' header "
            "before its HDF5 signature); save the variables from MATLAB (save -v7.3 or -v7) "
            "or export them as CSV")
    if kind == "mat73" and not h5py.is_hdf5(path):
        size = path.stat().st_size
        raise RecordingError(
            f"{path}: a MAT v7.3 file truncated or damaged: the MATLAB header is there but "
            f"not the HDF5 data after it ({size} bytes); copy the recording again")
    if kind not in ("mat5", "mat73", "text", "binary"):  # (v4 files have no signature)
        raise _refuse_other(path, kind, words, "a MAT file")
    if kind == "mat5":
        _check_mat5_elements(path)
    if kind == "mat73":
        try:
            with h5py.File(path, "r") as f:
                out = {}
                for k, ds in f.items():
                    if only is not None and k not in only:
                        continue
                    if isinstance(ds, h5py.Dataset) and not k.startswith("#"):
                        a = ds[()]
                        if ds.attrs.get("MATLAB_class", b"") in (b"char", "char"):
                            a = np.array(["".join(map(chr, np.asarray(a).reshape(-1)))])
                        elif ds.attrs.get("MATLAB_class", b"") in (b"logical", "logical"):
                            a = np.asarray(a).astype(np.bool_)
                        out[k] = a
                return out
        except OSError as exc:
            cut = re.search(r"eof = (\d+), sblock->base_addr = (\d+), stored_eof = (\d+)",
                            str(exc))
            if cut:  # (eof counts from the superblock, after MATLAB's 512-byte header)
                have, want = path.stat().st_size, int(cut[3])
                raise RecordingError(
                    f"{path}: a MAT v7.3 file truncated: it has {have} of the {want} bytes "
                    "its HDF5 superblock declares; copy the recording again") from None
            raise RecordingError(f"{path}: a damaged MAT v7.3 (HDF5) file ({_one_line(exc)}); "
                                 "copy the recording again") from None
    try:
        doc = scipy.io.loadmat(path, squeeze_me=False, variable_names=only)
    except Exception as exc:  # scipy raises MatReadError, ValueError, IndexError, ...
        if kind != "mat5":
            raise RecordingError(
                f"{path}: {words} that is not a MAT file (no 'MATLAB 5.0 MAT-file' header, "
                f"not HDF5, not MAT v4: {_one_line(exc)}); name a CSV in experiment.csv, or "
                "save the variables from MATLAB") from None
        raise RecordingError(f"{path}: a damaged MAT file ({_one_line(exc)}); save it again "
                             "from MATLAB or copy it again") from None
    out = {k: v for k, v in doc.items() if not k.startswith("__")}
    try:  # scipy reads MATLAB's logical arrays as uint8: its header says logical
        logical = {n for n, _, c in scipy.io.whosmat(path) if c == "logical"}
    except Exception:  # (a file loadmat read but whosmat cannot: no classes to add)
        logical = set()
    for k in logical & set(out):
        out[k] = np.asarray(out[k]).astype(np.bool_)
    return out


def write_tdms(path: Path, columns: dict[str, np.ndarray], units: dict[str, str],
               rate: float, metadata: dict[str, str], group: str = "DAQ") -> Path:
    """A recording as LabVIEW writes it: one group, a channel per signal with its unit and
    waveform time base (``wf_increment`` = 1/rate), the metadata as file properties."""
    from nptdms import ChannelObject, GroupObject, RootObject, TdmsWriter

    from pzh.files import write_atomic

    def write(p: Path) -> None:
        with TdmsWriter(p) as w:
            objs = [RootObject(properties=dict(metadata)), GroupObject(group)]
            for name, v in columns.items():
                objs.append(ChannelObject(group, name, np.asarray(v, dtype=np.float64),
                                          properties={"unit_string": units.get(name, ""),
                                                      "wf_increment": 1.0 / rate,
                                                      "wf_start_offset": 0.0}))
            w.write_segment(objs)

    return write_atomic(path, write)


def write_mat(path: Path, columns: dict[str, np.ndarray], metadata: dict[str, str]) -> Path:
    """A recording as a MATLAB v5 file: a column vector per signal, the metadata as text."""
    import scipy.io

    from pzh.files import write_atomic

    doc = {k: np.asarray(v, dtype=np.float64).reshape(-1, 1) for k, v in columns.items()}
    doc.update({k: str(v) for k, v in metadata.items() if k.isidentifier()})
    def write(p: Path) -> None:
        with p.open("wb") as fh:  # (a name without .mat would get one appended)
            scipy.io.savemat(fh, doc, format="5")

    return write_atomic(path, write)
