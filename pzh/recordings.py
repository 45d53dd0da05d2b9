"""Recordings in the formats lab software writes besides CSV: LabVIEW TDMS (npTDMS) and
MATLAB ``.mat`` files (scipy for v4-v7, h5py for v7.3, which is HDF5).

An experiment file maps roles to them with the same ``[columns]`` table as for a CSV: the
``column`` is a TDMS channel (in ``group``, or the only group that has a channel of that
name) or a MAT variable (a vector). A TDMS recording needs no time channel: without a
``time`` role the time base is the displacement channel's ``wf_increment`` (and
``wf_start_offset``), the waveform properties LabVIEW's DAQmx writes. A MAT recording names
its time vector. File properties (TDMS) and scalar or text variables (MAT) are the
recording's metadata, as a CSV's ``#`` header lines are.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pzh.errors import InputError

TIME_FROM_WAVEFORM = "(wf_increment)"
"""The column name under which a TDMS channel's waveform time base is returned."""


class RecordingError(InputError):
    """A recording that cannot be read as mapped; the message names the file and channel."""


def read_tdms(path: Path, columns: dict[str, tuple[str, str | None]], time_from: str | None
              ) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The mapped channels of a TDMS file by column name (``columns``: name -> (channel,
    group)), and its metadata; with ``time_from`` (a column name) the time base of that
    channel's waveform properties under :data:`TIME_FROM_WAVEFORM`."""
    from nptdms import TdmsFile

    try:
        f = TdmsFile.read(path)
    except Exception as exc:  # npTDMS raises ValueError, KeyError, struct.error, ...
        raise RecordingError(f"{path}: not a readable TDMS file ({exc})") from None
    groups = {g.name: g for g in f.groups()}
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
        out[name] = np.asarray(ch[:], dtype=np.float64)
    sizes = {n: v.size for n, v in out.items()}
    if len(set(sizes.values())) > 1:
        raise RecordingError(f"{path}: the mapped channels differ in length {sizes}; map "
                             "channels of one acquisition")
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


def read_mat(path: Path, names: list[str]) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The named vectors of a MAT file (v4-v7 by scipy, v7.3 by h5py) and its scalar or
    text variables as metadata."""
    variables = _mat_variables(path)
    out = {}
    for name in names:
        if name not in variables:
            have = sorted(k for k, v in variables.items() if np.asarray(v).size > 1)
            raise RecordingError(f"{path}: no variable {name!r}; the file's vectors are {have}; "
                                 "fix [columns]")
        v = np.asarray(variables[name])
        if v.ndim > 2 or (v.ndim == 2 and min(v.shape) != 1) or not np.issubdtype(
                v.dtype, np.number):
            raise RecordingError(f"{path}: variable {name!r} is {v.dtype} of shape {v.shape}; "
                                 "map a numeric vector (one column or row)")
        out[name] = v.reshape(-1).astype(np.float64)
    sizes = {n: v.size for n, v in out.items()}
    if len(set(sizes.values())) > 1:
        raise RecordingError(f"{path}: the mapped variables differ in length {sizes}")
    meta = {}
    for k, v in variables.items():
        a = np.asarray(v)
        if a.dtype.kind in "US":
            meta[k] = str(a.reshape(-1)[0]) if a.size else ""
        elif a.size == 1 and np.issubdtype(a.dtype, np.number):
            meta[k] = f"{a.reshape(-1)[0]:g}"
    return out, meta


def _mat_variables(path: Path) -> dict[str, np.ndarray]:
    import h5py
    import scipy.io

    if h5py.is_hdf5(path):  # v7.3
        try:
            with h5py.File(path, "r") as f:
                out = {}
                for k, ds in f.items():
                    if isinstance(ds, h5py.Dataset) and not k.startswith("#"):
                        a = ds[()]
                        if ds.attrs.get("MATLAB_class", b"") in (b"char", "char"):
                            a = np.array(["".join(map(chr, np.asarray(a).reshape(-1)))])
                        out[k] = a
                return out
        except OSError as exc:
            raise RecordingError(f"{path}: not a readable MAT v7.3 (HDF5) file ({exc})") from None
    try:
        doc = scipy.io.loadmat(path, squeeze_me=False)
    except (ValueError, TypeError, NotImplementedError, OSError) as exc:
        raise RecordingError(f"{path}: not a readable MAT file ({exc})") from None
    return {k: v for k, v in doc.items() if not k.startswith("__")}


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
