"""Generated bad inputs on every entry point: each is refused in one line, exit code 2.

Every case is input a user could write and pzh must refuse: a wrong type, a value out of its
physical range or of the wrong dimension, NaN or infinity, a truncated or foreign file, a
wrong encoding, a bad path. For each, ``pzh.cli.main`` must return 2 and print exactly one
line on stderr, ``pzh...: error: ...``, with no traceback, naming where the problem is (the
flag, or the file) and saying what to do. The cases are made from good files (the bundled
CSV, TDMS and MAT recordings, a built-in rig, small specs) by changing one thing.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from badinput import Case, assert_refused

ROOT = Path(__file__).resolve().parents[1]
FORMATS = ROOT / "measurements" / "formats"
# ---------------------------------------------------------------------------- values

BAD_NUMBERS = ["nan", "inf", "-inf", "abc", "", "1e400", "0x10", "--1"]
RANGES = {  # parameter -> values outside its physical range (SI)
    "air.pipe_A": ["1.5", "-0.01", "1", "2"], "air.pump": ["1.0", "-1e-9", "7"],
    "air.cylinder": ["-0.5", "1.01"], "fluid.viscosity": ["0", "-0.03", "-1e-9"],
    "fluid.density": ["0", "-870"], "fluid.bulk_modulus": ["0", "-1.5e9"],
    "loss.pipe_A": ["0", "-1"], "valves.transition_time": ["-0.05", "-1e-9"],
    "load.stiffness": ["-1"], "load.damping": ["-2"], "friction.coulomb": ["-1"],
    "friction.viscous": ["-0.5"], "mechanics.rod_mass": ["0", "-0.1"],
    "stack.capacitance": ["0", "-3.9e-5"], "valves.leakage": ["1.5", "-0.1"],
}
WRONG_DIMENSION = {"fluid.viscosity": ["30 ms", "0.03 Pa", "5 kg"],
                   "valves.transition_time": ["50 Hz", "5 mm"],
                   "fluid.density": ["870 kg", "1 m"], "air.pipe_A": ["1 %x", "0.02 m"]}


def _param_cases() -> list[Case]:
    out = []
    for name in RANGES:
        for v in BAD_NUMBERS + RANGES[name] + ["1e-400x", "0.1.2", "[0.1]", "true", "None"]:
            for cmd in ("simulate", "bode", "poles"):
                out.append(Case("--param", (cmd, "--param", f"{name}={v}")
                                + (("--cycles", "1") if cmd == "simulate" else ()),
                                ("--param",)))
    for name, vals in WRONG_DIMENSION.items():
        for v in vals:
            out.append(Case("--param", ("simulate", "--param", f"{name}={v}"), ("--param",)))
    for item in ("air.pipe_A", "=0.02", "air.pipe_Z=0.01", "air.pipe_A=0.01=2", "fluid=3"):
        out.append(Case("--param", ("simulate", "--param", item), ("--param", "pipe_Z",
                                                                     "fluid")))
    return out


def _params_toml_cases(tmp: Path) -> list[Case]:
    out = []
    k = 0

    def add(text: str | bytes, names: tuple[str, ...] = ()) -> None:
        nonlocal k
        f = tmp / f"params{k}.toml"
        k += 1
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        out.append(Case("--params TOML", ("simulate", "--params", str(f)), (f.name,) + names))

    for name in RANGES:
        for v in RANGES[name]:
            add(f'"{name}" = {v}\n')
        for v in ("nan", "inf", "-inf", '"abc"', "true", "[0.1]", '""'):
            add(f'"{name}" = {v}\n')
    for name, vals in WRONG_DIMENSION.items():
        for v in vals:
            add(f'"{name}" = "{v}"\n')
    good = b'"air.pipe_A" = 0.02\n"fluid.viscosity" = 0.05\n'
    for cut in (1, 5, 12, 22, 25):
        add(good[:cut])
    add(b"\xff\xfe" + '"air.pipe_A" = 0.02\n'.encode("utf-16-le"))
    add(b'"air.pipe_A" = 0.02\n# caf\xe9\n')
    add(b"\x00\x01\x02PK\x03\x04 binary")
    add('[air]\npipe_A = 0.02\n')
    add('"air.pipe_A" = 0.02\n"air.pipe_A" = 0.03\n')
    out.append(Case("--params TOML", ("simulate", "--params", str(tmp / "missing.toml")),
                    ("missing.toml",)))
    out.append(Case("--params TOML", ("simulate", "--params", str(tmp)), (tmp.name,)))
    return out


def _params_json_cases(tmp: Path) -> list[Case]:
    good = json.loads((ROOT / "identification" / "results" / "lab" / "result.json")
                      .read_text())
    out = []
    k = 0

    def add(doc: object | bytes, names: tuple[str, ...] = ()) -> None:
        nonlocal k
        f = tmp / f"result{k}.json"
        k += 1
        f.write_bytes(doc if isinstance(doc, bytes) else json.dumps(doc).encode())
        out.append(Case("--params result.json", ("simulate", "--params", str(f), "--cycles",
                                                  "1"), (f.name,) + names))

    for doc in ([1, 2], "text", 3.5, None, {}, {"parameters": []}, {"parameters": "x"},
                {"parameters": {"air.pipe_A": 0.02}}, {"parameters": {"air.pipe_A": {}}}):
        add(doc)
    for name in ("air.pipe_A", "fluid.viscosity", "air.cylinder", "valves.transition_time"):
        for v in (math.nan, math.inf, -1.0, 1.5 if name.startswith("air") else -0.5, "0.02",
                  None, [0.1], True):
            bad = json.loads(json.dumps(good))
            bad.pop("rig", None)
            bad["parameters"][name] = {**bad["parameters"].get(name, {}), "estimate": v}
            add(json.loads(json.dumps(bad)) if not isinstance(v, float) or math.isfinite(v)
                else json.dumps(bad).encode())
        bad = json.loads(json.dumps(good))
        bad.pop("rig", None)
        bad["fixed"] = {name.replace("pipe_A", "pump").replace("cylinder", "connectors")
                        .replace("fluid.viscosity", "fluid.density")
                        .replace("valves.transition_time", "load.damping"): -3.0}
        add(bad)
    text = json.dumps(good).encode()
    for frac in (0.0001, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99):
        add(text[: int(len(text) * frac)])
    moved = json.loads(json.dumps(good))
    moved["rig"] = "../no-such-rig.toml"
    add(moved, ("no-such-rig",))
    changed = json.loads(json.dumps(good))
    changed["rig_identity"]["sha256"] = "0" * 64
    add(changed, ("changed",))
    return out


def _experiment_cases(tmp: Path) -> list[Case]:
    src = FORMATS / "csv"
    shutil.copy(src / "osc-B-50Hz.csv", tmp / "osc-B-50Hz.csv")
    base = (src / "osc-B-50Hz.toml").read_text()
    out = []
    k = 0

    def add(text: str | bytes, names: tuple[str, ...] = ()) -> None:
        nonlocal k
        f = tmp / f"exp{k}.toml"
        k += 1
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        out.append(Case("experiment file", ("inspect", str(f)), (f.name,) + names))

    freq = 'frequency = "50 Hz"'
    for v in ('"abc Hz"', '"-5 Hz"', '"0 Hz"', '"5 m"', "true", "[50]", '"nan Hz"', '"inf Hz"',
              "nan", "{ a = 1 }"):
        add(base.replace(freq, f"frequency = {v}"))
    for v in ('"oscilation"', "3", "true"):
        add(base.replace('kind = "oscillation"', f"kind = {v}"))
    for v in ('"one-sided-C"', '"duty:B=0.9-0.1"', "5", '""'):
        add(base.replace('pattern = "one-sided-B"', f"pattern = {v}"))
    for v in ('"no-such-rig"', '"missing.toml"', "3"):
        add(base.replace('rig = "nasser2000-double-ended"', f"rig = {v}"))
    for v in ('"missing.csv"', "3", '""', '"."'):
        add(base.replace('csv = "osc-B-50Hz.csv"', f"csv = {v}"))
    unit = 'displacement = { column = "x_um", unit = "um" }'
    for v in ('"kg"', '"V"', '"abc"', "3", '"s"', '"mA"', '""'):
        add(base.replace(unit, f'displacement = {{ column = "x_um", unit = {v} }}'))
    for v in ('"x_mm"', "3", '""'):
        add(base.replace(unit, f'displacement = {{ column = {v}, unit = "um" }}'),
            ("osc-B-50Hz.csv",))
    add(base.replace(unit, 'displacement = { column = "x_um", unit = "um", scale = 2 }'))
    add(base.replace('time = { column = "time_s", unit = "s" }',
                     'time = { column = "time_s", unit = "Hz" }'))
    for unit in ("ms", "us", "min"):  # against the header's sample_rate_Hz
        add(base.replace('time = { column = "time_s", unit = "s" }',
                         f'time = {{ column = "time_s", unit = "{unit}" }}'), ("osc-B-50Hz.csv",))
    add(base.replace('current = { column = "current_mA", unit = "mA" }',
                     'current = { column = "current_mA", unit = "mV" }'))
    half = 'vibrometer_half_range = "2500 um"'
    for v in ('"-1 um"', '"0 um"', '"2500 s"', "nan", "true", '"abc"', "[1]"):
        add(base.replace(half, f"vibrometer_half_range = {v}"))
    for key, vals in {"lowpass": ('"-5 Hz"', '"5 s"', '"abc"', "true"),
                      "resample": ('"-1 kHz"', '"1 m"', "true"),
                      "gaps": ('"fill"', "3"), "remove_offset": ('"yes"', "2"),
                      "open_level": ('"3 A"', '"abc"', "true"),
                      "debounce": ('"-1 ms"', '"5 V"', "true")}.items():
        for v in vals:
            add(base.replace(half, f"{half}\n{key} = {v}"))
    for key, vals in {"charge": ('"-6 mC"', '"6 mA"', '"abc"', "true", '"nan mC"'),
                      "waveform": ('"sine"', "3"), "phase": ('"valve"', "1"),
                      "time_constant": ('"-1 ms"', '"1 Hz"', '"1 s"', "true"),
                      "bandwidth": ('"-5 kHz"', '"5 ms"'), "mains": ('"55 Hz"', "true",
                                                                      '"5 ms"'),
                      "tolerance": ('"abc"', "true")}.items():
        for v in vals:
            add(base + f"\n[drive]\n{key} = {v}\n")
    for v in ('"utf-32"', '"ascii"', "3"):
        add(base + f"\n[csv]\nencoding = {v}\n")
    add(base + '\n[csv]\ndelimiter = "|"\n')
    add(base.replace("[experiment]", "[[experiment]]"))
    add(base.replace("[columns]", "[[columns]]"))
    add(base + "\nunknown_key = 3\n")
    raw = base.encode()
    for frac in (0.0, 0.05, 0.2, 0.35, 0.5, 0.8):
        add(raw[: int(len(raw) * frac)])
    add(b"\xff\xfe" + base.encode("utf-16-le"))
    add(base.encode().replace(b"Synthetic", b"Synth\xe9tic"))
    add(b"\x89PNG\r\n\x1a\n\x00\x00binary")
    out.append(Case("experiment file", ("inspect", str(tmp / "none.toml")), ("none.toml",)))
    out.append(Case("experiment file", ("inspect", str(tmp)), (tmp.name,)))
    return out


def _csv_cases(tmp: Path) -> list[Case]:
    base_toml = (FORMATS / "csv" / "osc-B-50Hz.toml").read_text()
    lines = (FORMATS / "csv" / "osc-B-50Hz.csv").read_text().splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("time_s"))
    out = []
    k = 0

    def add(data: str | bytes, names: tuple[str, ...] = ()) -> None:
        nonlocal k
        c = tmp / f"rec{k}.csv"
        f = tmp / f"rec{k}.toml"
        k += 1
        c.write_bytes(data if isinstance(data, bytes) else data.encode())
        f.write_text(base_toml.replace('csv = "osc-B-50Hz.csv"', f'csv = "{c.name}"'))
        out.append(Case("CSV recording", ("inspect", str(f)), (c.name, f.name) + names))

    body = lines[header + 1:]
    for row in (0, 3, 50, 333, len(body) // 2, len(body) - 40, len(body) - 2):
        for cell in ("abc", "", "nan", "inf", "1,5,7", "-inf", "1e400"):
            b = list(body)
            cols = b[row].split(",")
            cols[4 if len(cols) > 4 else -1] = cell
            b[row] = ",".join(cols)
            add("\n".join(lines[:header + 1] + b) + "\n")
    for row in (1, 10, 100):
        b = list(body)
        b[row] = b[row - 1]  # a repeated time
        add("\n".join(lines[:header + 1] + b) + "\n")
        b = list(body)
        b[row], b[row + 1] = b[row + 1], b[row]  # time going back
        add("\n".join(lines[:header + 1] + b) + "\n")
    add("")
    add("\n".join(lines[:header + 1]) + "\n")
    add("\n".join(lines[:header + 1] + body[:2]) + "\n")
    add("\n".join([lines[header].replace("x_um", "x_nm")] + body) + "\n")
    add(b"PK\x03\x04" + bytes(200))
    add(b"\x89HDF\r\n\x1a\n" + bytes(200))
    add(b"\x00" * 300)
    add(b"\xff\xfe\x00\x00" + b"x" * 50)
    return out


def _binary_cases(tmp: Path) -> list[Case]:
    out = []
    for kind, suffix in (("tdms", ".tdms"), ("mat", ".mat")):
        toml = (FORMATS / kind / "osc-B-50Hz.toml").read_text()
        data = (FORMATS / kind / f"osc-B-50Hz{suffix}").read_bytes()
        fracs = [0.0, 0.0002, 0.0005, 0.001, 0.002, 0.003, 0.005, 0.01, 0.02, 0.03, 0.05]
        fracs += [j / 50 for j in range(3, 50)]
        payloads = [data[: int(len(data) * f)] for f in fracs]
        payloads += [b"PK\x03\x04" + bytes(100), b"time_s,x_um\n0,1\n", b"\x89HDF\r\n\x1a\n"
                     + bytes(64), bytes(100), b"TDSm" + bytes(3), b"MATLAB 5.0 MAT-file" +
                     bytes(10)]
        for i, payload in enumerate(payloads):
            d = tmp / f"{kind}{i}"
            d.mkdir()
            (d / f"osc-B-50Hz{suffix}").write_bytes(payload)
            (d / "osc-B-50Hz.toml").write_text(toml)
            out.append(Case(f"{kind.upper()} recording", ("inspect", str(d / "osc-B-50Hz.toml")),
                            (f"osc-B-50Hz{suffix}",)))
    return out


SPEC = """[fit]
name = "bad"
rig = "nasser2000-double-ended"

[[experiments]]
file = "{exp}"
{entry}
[parameters]
"air.pipe_B" = {{ guess = 0.005, min = 0.0005, max = 0.05 }}
{params}
{tail}
"""


def _spec_cases(tmp: Path) -> list[Case]:
    exp = str(FORMATS / "csv" / "osc-B-50Hz.toml")
    out = []
    k = 0

    def add(entry: str = "", params: str = "", tail: str = "", text: bytes | None = None,
            names: tuple[str, ...] = ()) -> None:
        nonlocal k
        f = tmp / f"spec{k}.toml"
        k += 1
        f.write_bytes(text if text is not None else
                      SPEC.format(exp=exp, entry=entry, params=params, tail=tail).encode())
        out.append(Case("fit spec", ("fit", str(f), "--out", str(tmp / f"fitout{k}")),
                        (f.name,) + names))

    for key, vals in {"weight": ("0", "-1", '"a"', "nan", "inf", "true"),
                      "points_per_cycle": ("0", "3", "2.5", '"x"', "true", "-40"),
                      "drive_gain_sd": ("0.5", "-0.1", "nan", '"1 %"'),
                      "window": ('["1 s"]', '["1 s", "2 s", "3 s"]', '["2 s", "1 s"]',
                                 '["1 Hz", "2 Hz"]', '["50 s", "60 s"]', "3", '"0 s"'),
                      "drive": ('"estimated"', "3"), "file": ('"missing.toml"', "3")}.items():
        for v in vals:
            add(entry=f"{key} = {v}")
    for name, vals in {"air.pipe_A": ("{ guess = 0.5, min = 0.001, max = 1.5 }",
                                      "{ guess = -0.01, min = -0.1, max = 0.1 }",
                                      "{ guess = nan, min = 0.001, max = 0.1 }",
                                      "{ guess = 0.01, min = 0.001 }",
                                      "{ guess = 0.01, min = 0.02, max = 0.1 }",
                                      "{ guess = \"a\", min = 0.001, max = 0.1 }",
                                      "{ guess = 0.01, min = 0.001, max = 0.1, transform = "
                                      "\"exp\" }", "0.01", "{ guess = 0.01, min = 0, max = "
                                      "0.1, transform = \"log\" }"),
                       "fluid.viscosity": ("{ guess = 0.05, min = -0.01, max = 0.1 }",
                                           "{ guess = 0.05, min = 0.01, max = inf }"),
                       "air.pipe_Z": ("{ guess = 0.01, min = 0.001, max = 0.1 }",)}.items():
        for v in vals:
            add(params=f'"{name}" = {v}')
    for name, vals in {"air.pipe_A": ("1.5", "-0.01", "nan", '"abc"', "true"),
                       "fluid.viscosity": ("0", "-1", '"30 ms"', "inf"),
                       "valves.transition_time": ("-0.05", '"50 Hz"'),
                       "air.pipe_B": ("0.01",), "air.pipe_Q": ("0.01",)}.items():
        for v in vals:
            add(tail=f'[fixed]\n"{name}" = {v}')
    for v in ("{ mean = 0.005 }", "{ mean = 0.005, sd = 0 }", "{ mean = 0.005, sd = -1 }",
              "{ mean = 0.005, sd = nan }", "{ sd = 0.001 }", "0.005"):
        add(tail=f'[priors]\n"air.pipe_B" = {v}')
    add(tail='[priors]\n"air.pump" = { mean = 0.005, sd = 0.001 }')
    for key, vals in {"max_nfev": ("0", "-1", "2.5", '"a"', "true"),
                      "time_budget": ('"0 s"', '"-1 s"', '"5 m"', '"abc"', "true"),
                      "multistart": ("-1", "0.5"), "profile": ("-2",), "seed": ("-1",)}.items():
        for v in vals:
            add(tail=f"[solver]\n{key} = {v}")
    good = SPEC.format(exp=exp, entry="", params="", tail="")
    add(text=good.replace("[[experiments]]", "[experiments]").encode())
    add(text=good.replace("[parameters]", "[[parameters]]").encode())
    add(text=(good + "\n[solver]\nmax_nfv = 3\n").encode())
    add(text=good.replace('"air.pipe_B" = { guess = 0.005, min = 0.0005, max = 0.05 }', "")
        .encode())
    raw = good.encode()
    for frac in (0.0, 0.1, 0.25, 0.5, 0.62, 0.9):
        add(text=raw[: int(len(raw) * frac)])
    add(text=b"\xff\xfe" + good.encode("utf-16-le"))
    add(text=good.encode().replace(b"bad", b"b\xe4d"))
    return out


SWEEP = """method = "{method}"
cycles = 1
{extra}
[operating]
pattern = "offset25-BA"
freq_hz = 5.0

[parameters]
{params}
"""


def _sweep_cases(tmp: Path) -> list[Case]:
    out = []
    k = 0

    def add(params: str = '"air.pipe_A" = [0.01, 0.02]', method: str = "grid", extra: str = "",
            text: bytes | None = None) -> None:
        nonlocal k
        f = tmp / f"sweep{k}.toml"
        k += 1
        f.write_bytes(text if text is not None else
                      SWEEP.format(method=method, extra=extra, params=params).encode())
        out.append(Case("sweep spec", ("sweep", str(f), "--jobs", "1", "--quiet", "--out",
                                       str(tmp / f"sweepout{k}")), (f.name,)))

    for name in ("air.pipe_A", "fluid.viscosity", "valves.transition_time", "loss.pipe_B",
                 "fluid.density"):
        for v in RANGES.get(name, ["-1"]) + ["nan", "inf", '"abc"', "true"]:
            add(params=f'"{name}" = [{v}]')
        for v in WRONG_DIMENSION.get(name, ['"5 V"']):
            add(params=f'"{name}" = ["{v}"]')
    for v in ('"6.5 mA"', '"-6.5 mC"', "0", '"abc"', "true", "nan"):
        add(params=f"amplitude = [{v}]")
        add(extra=f"amplitude = {v}")
    for v in ('"-1 mm"', '"30 s"', '"abc"'):
        add(params=f'"stack.free_stroke" = [{v}]')
    add(params='"air.pipe_Z" = [0.01]')
    add(params='"air.pipe_A" = 0.01')
    add(params='"air.pipe_A" = []')
    add(method="sobol", params='"air.pipe_A" = [0.02, 0.01]')
    add(method="sobol", params='"air.pipe_A" = [0.01]')
    add(method="sobol", extra="samples = 10")
    add(method="montecarlo")
    for extra in ("samples = 0", "samples = -4", "samples = 2.5", "cycles = 0", "levels = 1",
                  "seed = -1", "log = true", 'log = { "air.pipe_A" = "yes" }',
                  'outputs = ["speed"]', 'outputs = "speed_mm_s"', "unknown = 1"):
        add(extra=extra)
    base = SWEEP.format(method="grid", extra="", params='"air.pipe_A" = [0.01]')
    for v in ("0", "-5", "nan", '"5 Hz"', "true", "[]"):
        add(text=base.replace("freq_hz = 5.0", f"freq_hz = {v}").encode())
    for v in ('"offset99"', "3"):
        add(text=base.replace('pattern = "offset25-BA"', f"pattern = {v}").encode())
    raw = base.encode()
    for frac in (0.0, 0.1, 0.3, 0.55):
        add(text=raw[: int(len(raw) * frac)])
    add(text=b"\xff\xfe" + base.encode("utf-16-le"))
    return out


def _rig_cases(tmp: Path) -> list[Case]:
    out = []
    k = 0

    def add(text: str | bytes) -> None:
        nonlocal k
        f = tmp / f"rig{k}.toml"
        k += 1
        f.write_bytes(text if isinstance(text, bytes) else text.encode())
        out.append(Case("rig file", ("rig", "show", str(f)), (f.name,)))

    head = 'base = "nasser2000-double-ended"\nname = "child"\n'
    for section, key, vals in (
            ("fluid", "viscosity", ('"-1 Pa*s"', '"0 Pa*s"', '"30 ms"', "0.03", "nan",
                                    '"abc"', "true")),
            ("fluid", "air_fraction", ("1.5", "-0.1", '"1 %"', "nan")),
            ("fluid", "bulk_modulus", ('"-1 GPa"', '"1 m"')),
            ("fluid", "gamma", ("0.5", "3", "nan")),
            ("stack", "stiffness", ('"-37 N/um"', '"37 N"', "37")),
            ("stack", "capacitance", ('"-39 uF"', '"39 V"')),
            ("stack", "max_voltage", ('"-150 V"', '"150 A"')),
            ("valves", "transition_time", ('"-50 ms"', '"50 Hz"')),
            ("valves", "leakage", ("1.5", "-1")),
            ("valves", "law", ('"turbulent"',)),
            ("load", "stiffness", ('"-1 N/m"',)),
            ("mechanics", "rod_mass", ('"0 kg"', '"-1 g"', '"1 m"')),
            ("cylinder", "kind", ('"triple"',)),
            ("friction", "coulomb", ('"-1 N"', '"1 m"', "nan", "true")),
            ("friction", "viscous", ('"-1 N*s/m"', '"1 N"')),
            ("load", "damping", ('"-1 N*s/m"', '"3 kg"')),
            ("load", "force", ('"3 m"', "nan", "true")),
            ("fluid", "density", ('"-870 kg/m^3"', '"870 kg"', "0")),
            ("fluid", "fill_pressure", ('"-1 bar"', '"1 m"')),
            ("stack", "free_stroke", ('"-30 um"', '"30 s"')),
            ("stack", "rated_voltage", ('"0 V"', '"150 A"')),
            ("mechanics", "rod_stiffness", ('"-1 N/m"', '"5 kg"'))):
        for v in vals:
            add(head + f"\n[{section}]\n{key} = {v}\n")
    for base in ('"no-such-rig"', '"missing.toml"', "3", '"rig0.toml"'):
        add(f"base = {base}\nname = \"child\"\n")
    loop = tmp / "loop.toml"
    loop.write_text('base = "loop.toml"\nname = "loop"\n')
    out.append(Case("rig file", ("rig", "show", str(loop)), ("loop.toml",)))
    add(head + "\nunknown = 3\n")
    add(head + "\n[fluid]\nviscosity = \"0.05 Pa*s\"\nviscosity = \"0.06 Pa*s\"\n")
    add(b"\xff\xfe" + head.encode("utf-16-le"))
    add(head.encode() + b"# \xe9\n")
    for frac in (0.1, 0.4):
        add(head.encode()[: int(len(head) * frac)])
    add(b"\x00binary")
    # the cylinder's offset against its kind; segment keys of the wrong type; a group without
    # a name; a wall softer than rubber; an experiment description given as a rig
    add(head + '\n[cylinder]\nkind = "single-ended"\n')
    add(head + '\n[cylinder]\ninitial_offset = "2 mm"\n')
    full = (ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml").read_text()
    seg = full.index('{ D = "15.875 mm"') + 1
    for bad in (" lumps = true,", ' lumps = "4",', " lumps = 2.5,", ' group = "",',
                ' group = " ",', ' group = "pump ",',
                ' wall = { thickness = "1 mm", modulus = "190 Pa" },'):
        add(full[:seg] + bad + full[seg:])
    for key in ("[fluid]\nviscosty = 1", "temperature = 3", "[valves]\nopening = 1"):
        f = tmp / f"rig{k}.toml"
        k += 1
        f.write_text(head + key + "\n")
        out.append(Case("rig file", ("rig", "show", str(f)), ("takes:",)))
    exp = tmp / "experiment.toml"
    exp.write_text('[experiment]\nkind = "pumping"\n[columns]\ntime = "t"\n')
    out.append(Case("rig file", ("rig", "show", "--rig", str(exp)), ("experiment description",)))
    return out


def _output_cases(tmp: Path) -> list[Case]:
    out = []
    folder = tmp / "afolder"
    folder.mkdir()
    afile = tmp / "afile.txt"
    afile.write_text("x")
    for flag, values in (("--out", [str(folder), str(tmp / ("x" * 300 + ".csv")),
                                    "/proc/no/such/place.csv", str(afile / "sub.csv")]),
                         ("--plot", [str(tmp / "p.csv"), str(tmp / "p.xyz"),
                                     str(tmp / ("p" * 300 + ".png")), str(folder),
                                     "/proc/no/p.png"])):
        for v in values:
            for cmd in (("simulate", "--cycles", "1"), ("simulate", "--pattern", "one-sided-B",
                                                        "--cycles", "1"),
                        ("simulate", "--freq", "20", "--cycles", "1"),
                        ("simulate", "--pattern", "onset50", "--cycles", "1"),
                        ("simulate", "--solver", "idas", "--cycles", "1")):
                out.append(Case("output path", (*cmd, flag, v), (flag,)))
    for v in (str(afile), str(tmp / ("d" * 300))):
        for cmd in (("fit",), ("sweep", str(FORMATS / "none.toml"))):
            out.append(Case("output path", (*cmd, "--out", v), ("--out", "none.toml")))
    for v in (str(afile / "x.csv"), str(tmp / ("y" * 260 + ".csv"))):
        for cmd in (("predict", "--freqs", "1:5:3"), ("bode",), ("force",)):
            out.append(Case("output path", (*cmd, "--out", v), ("--out",)))
    for v in (".", "..", str(tmp) + "/."):  # a folder by its name alone: no file to write
        for cmd in (("simulate", "--cycles", "1"), ("force",)):
            out.append(Case("output path", (*cmd, "--out", v), ("--out", "names a folder")))
    return out


def _report_cases(tmp: Path) -> list[Case]:
    """``pzh report`` on folders whose result.json is cut short, not JSON or not a result."""
    good = (ROOT / "identification" / "results" / "lab" / "result.json").read_bytes()
    docs = [good[: int(len(good) * f)] for f in (0.0, 0.001, 0.05, 0.3, 0.6, 0.95)]
    docs += [b"[1, 2]", b"{}", b'{"parameters": 3}', b"\xff\xfe{", b"null",
             b'{"parameters": {"air.pipe_A": {"estimate": 0.01}}}']
    out = []
    for i, doc in enumerate(docs):
        d = tmp / f"fit{i}"
        d.mkdir()
        (d / "result.json").write_bytes(doc)
        out.append(Case("output path", ("report", str(d)), (f"fit{i}",)))
    return out


def _other_kind_cases(tmp: Path) -> list[Case]:
    """Files of one kind given where another belongs, names that would leave their folder,
    priors the bounds contradict, keys that do nothing where they are written, flags whose
    sum or product is beyond a limit, a report whose file is a folder."""
    exp = str(FORMATS / "csv" / "osc-B-50Hz.toml")
    out = []

    def spec(name: str, text: str, *names: str) -> None:
        f = tmp / f"{name}.toml"
        f.write_text(text)
        out.append(Case("fit spec", ("fit", str(f), "--out", str(tmp / f"out-{name}")),
                        (f.name, *names)))

    good = SPEC.format(exp=exp, entry="", params="", tail="")
    for i, bad in enumerate(("../../x", "lab/run1", "", " a", ".", "a\\b")):
        spec(f"name{i}", good.replace('name = "bad"', f'name = "{bad}"'), "fit.name")
    for i, mean in enumerate(("0.5", "1e-5", "-1")):
        spec(f"prior{i}", good.replace("{tail}", "") + f'\n[priors]\n"air.pipe_B" = '
             f"{{ mean = {mean}, sd = 0.001 }}\n", "priors.air.pipe_B")
    for i, steady in enumerate(("true", '"every-cycle"')):  # a steady period, a drive as taken
        spec(f"steady{i}", SPEC.format(exp=exp, entry=f'steady = {steady}\ndrive = "recorded"',
                                       params="", tail=""), "experiments[0]: steady")
    spec("sweep-as-fit", (ROOT / "notebooks" / "sobol.toml").read_text(), "pzh sweep")
    csv = FORMATS / "csv" / "osc-B-50Hz.csv"
    spec("experiment-as-fit", Path(exp).read_text().replace('"osc-B-50Hz.csv"', f'"{csv}"'),
         "pzh inspect")
    for i, (extra, params) in enumerate((
            ('[log]\n"air.pipe_A" = true\n', '"air.pipe_A" = [0.01, 0.02]'),
            ("", '"air.pipe_A" = { low = 0.01, high = 0.02 }'),
            ("", "air.pipe_A = [0.01, 0.02]"))):
        f = tmp / f"sweep-kind{i}.toml"
        f.write_text(SWEEP.format(method="grid", extra="", params=params) + extra)
        out.append(Case("sweep spec", ("sweep", str(f), "--quiet", "--backend", "serial",
                                       "--out", str(tmp / f"sw{i}")),
                        ("[log]", "parameters.air")))
    syn = ("synth", "--freq", "50", "--out", str(tmp / "syn"))
    for extra, name in ((("--cycles", "0.5"), "--cycles"), (("--cycles", "0.1"), "--cycles"),
                        (("--cycles", "9999", "--settle-cycles", "2"), "--settle-cycles"),
                        (("--cycles", "5000", "--settle-cycles", "6000"), "--settle-cycles"),
                        (("--rate", "1 GHz"), "--rate"), (("--rate", "300 MHz"), "--rate"),
                        (("--pattern", "one-sided-C"), "--pattern")):
        out.append(Case("command-line flags", (*syn, *extra), (name,)))
    # a rig whose error is in its base; the array of paths written as one table; infinity
    parent = tmp / "parent.toml"
    parent.write_text('base = "nasser2000-double-ended"\nname = "p"\n[mechanics]\n'
                      'rod_mass = "0.05 kgs"\n')
    child = tmp / "child.toml"
    child.write_text('base = "parent.toml"\nname = "c"\n')
    out.append(Case("rig file", ("rig", "show", str(child)), ("in its base", "parent.toml")))
    full = (ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml").read_text()
    flat = tmp / "paths-table.toml"
    flat.write_text(full[:full.index("[[paths]]")] + '[paths]\nname = "pump"\n')
    out.append(Case("rig file", ("rig", "show", str(flat)), ("[[paths]]",)))
    inf = tmp / "inf.toml"
    inf.write_text('base = "nasser2000-double-ended"\nname = "c"\n[fluid]\nviscosity = inf\n')
    out.append(Case("rig file", ("rig", "show", str(inf)), ("fluid.viscosity",)))
    # result.json without its status or an estimate; a TOML parameter file's unquoted dots
    good_json = json.loads((ROOT / "identification" / "results" / "lab" / "result.json")
                           .read_text())
    for i, cut in enumerate(("status", "estimate")):
        doc = json.loads(json.dumps(good_json))
        if cut == "status":
            del doc["status"]
        else:
            del doc["parameters"]["air.pipe_A"]["estimate"]
        f = tmp / f"cut{i}" / "result.json"
        f.parent.mkdir()
        f.write_text(json.dumps(doc))
        out.append(Case("--params result.json", ("poles", "--count", "3", "--params", str(f)),
                        ("status", "parameters.air.pipe_A")))
    dotted = tmp / "dotted.toml"
    dotted.write_text("air.pipe_A = 0.02\n")
    out.append(Case("--params TOML", ("poles", "--count", "3", "--params", str(dotted)),
                    ('"air.pipe_A"',)))
    # bounds swapped; a rig given as a fit spec; a --set behind a refused transition time
    spec("swapped", good.replace("min = 0.0005, max = 0.05", "min = 0.05, max = 0.0005"),
         "min")
    spec("rig-as-fit", full, "a rig file")
    out.append(Case("command-line flags", ("timing", "--freq", "3", "--set",
                                           "valves.transition_time=0.4 s"),
                    ("--set valves.transition_time",)))
    # flags the command does not take: named by the command's own parser; a negative value
    for argv, name in ((("simulate", "--frequency", "3"), "did you mean --freq"),
                       (("rig", "list", "extra"), "pzh rig list --help"),
                       (("simulate", "--cycles", "1", "--amplitude", "-6.5mC"), "--amplitude"),
                       (("simulate", "--freq", "3 m"), "--freq"),
                       (("synth", "--freq", "50 kg", "--out", str(tmp / "s")), "--freq")):
        out.append(Case("command-line flags", argv, (name,)))
    # files of another kind given as --params; a key of [experiment] written in [columns]
    for other in (ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml", Path(exp),
                  ROOT / "identification" / "lab.toml"):
        f = tmp / f"params-{other.stem}.toml"
        f.write_text(other.read_text())
        out.append(Case("--params TOML", ("poles", "--count", "3", "--params", str(f)),
                        ("not a parameter file",)))
    out.append(Case("--params TOML", ("predict", "--freqs", "3:3:1", "--bands", "2",
                                      "--params", str(dotted)), ("covariance",)))
    moved = tmp / "steady-in-columns" / "osc-B-50Hz.toml"
    moved.parent.mkdir()
    shutil.copy(FORMATS / "csv" / "osc-B-50Hz.csv", moved.parent)
    moved.write_text(Path(exp).read_text().replace("[columns]\n", "[columns]\nsteady = true\n"))
    out.append(Case("experiment file", ("inspect", str(moved)), ("[experiment]",)))
    # tabulated tests: a pumping metric on a one-sided pattern; two of one name
    table = ('[[summaries]]\nname = "t10"\npattern = "one-sided-B"\nfrequency = "10 Hz"\n'
             'targets.{metric} = {{ value = "45 um", sd = "2 %" }}\n')
    head = '[fit]\nname = "tab"\n[parameters]\n"air.pipe_B" = { guess = 0.005, min = 0.0005, ' \
           'max = 0.05 }\n'
    spec("dx-one-sided", head + table.format(metric="dx"), "summaries[0].targets.dx")
    spec("twice", head + 2 * table.format(metric="pp"), "two tests are named")
    # a rig's reservoirs as an array, a segment's fittings as one table
    res = full.replace("[[paths]]", '[[reservoirs]]\nname = "tank"\npressure = "2 bar"\n\n'
                       "[[paths]]", 1)
    f = tmp / "reservoirs-array.toml"
    f.write_text(res)
    out.append(Case("rig file", ("rig", "show", str(f)), ("[reservoirs.tank]",)))
    f = tmp / "fittings-table.toml"
    f.write_text(full.replace('{ D = "15.875 mm"', '{ fittings = { kind = "bend", angle = 90, '
                              'radius = "5 mm" }, D = "15.875 mm"', 1))
    out.append(Case("rig file", ("rig", "show", str(f)), ("fittings = [",)))
    rhead = 'base = "nasser2000-double-ended"\nname = "child"\n'
    # keys in the wrong place or form: a base inside a table, a wall as a word, a terminal's
    # case, a derived rig's one path, a bare [reservoirs], a zero correction frequency
    for i, (text, name) in enumerate((
            ('name = "c"\n[fluid]\nbase = "nasser2000-double-ended"\n', "fluid.base"),
            (rhead + '[fluid]\ninertance_correction_frequency = 0\n', '"off"'),
            (rhead + '[reservoirs]\npressure = "1 bar"\n', "[reservoirs.tank]"),
            (full.replace('wall = { thickness = "0.7112 mm", modulus = "190 GPa" }',
                          'wall = "steel"'), "wall = {"),
            (full.replace('to = "cylinder.B"', 'to = "Cylinder.B"', 1), "case-sensitive"),
            (rhead + '[[paths]]\nname = "B"\nfrom = "junction"\nto = "cylinder.B"\n'
             '[[paths.components]]\nname = "SPB"\nsegments = [{ D = "1.75 mm", L = '
             '"140 mm", valve = "B" }]\n', "replace its base's paths whole"))):
        f = tmp / f"rig-placed{i}.toml"
        f.write_text(text)
        out.append(Case("rig file", ("rig", "show", str(f)), (name,)))
    result = ROOT / "identification" / "results" / "lab" / "result.json"
    out.append(Case("rig file", ("simulate", "--cycles", "1", "--rig", str(result)),
                    ("--params",)))
    # fit specs: a parameter as a list, unquoted dots, drive parameters listed, a window as a
    # table, experiments inside [fit]
    for i, (entry, params, names) in enumerate((
            ("", '"air.pipe_A" = [0.009, 1e-6, 0.2]', ("guess = ...",)),
            ("", "air.pipe_A = { guess = 0.009, min = 1e-6, max = 0.2 }", ("name quoted",)),
            ("", '"drive.lag" = { guess = 1e-4, min = 0, max = 1e-3 }', ("time_constant",)),
            ("", '[fixed]\n"drive.lag" = 0.0', ("time_constant",)),
            ('window = { start = "0 s", end = "0.06 s" }', "", ("window = [",)))):
        spec(f"placed{i}", SPEC.format(exp=exp, entry=entry, params=params, tail=""), *names)
    spec("experiments-in-fit", f'[fit]\nexperiments = ["{exp}"]\n[parameters]\n'
         '"air.pipe_B" = { guess = 0.005, min = 0.0005, max = 0.05 }\n', "[[experiments]]")
    notres = tmp / "r.json"
    notres.write_text('{"a": 1}')
    out.append(Case("output path", ("report", str(notres)), ("r.json",)))
    folder = tmp / "report-folder"
    folder.mkdir()
    shutil.copy(ROOT / "identification" / "results" / "lab" / "result.json", folder)
    (folder / "report.md").mkdir()
    out.append(Case("output path", ("report", str(folder)), ("report.md",)))
    return out


def _probe_cases(tmp: Path) -> list[Case]:
    """Results, outputs and flags a new user gets subtly wrong (a result.json altered by hand,
    an output that loops, a name that leaves its folder, sizes that would run for ever)."""
    good = json.loads((ROOT / "identification" / "results" / "lab" / "result.json").read_text())
    out = []

    def result(name: str, change) -> str:
        doc = json.loads(json.dumps(good))
        change(doc)
        f = tmp / f"{name}.json"
        f.write_text(json.dumps(doc))
        return str(f)

    for name, change in (("rig42", lambda d: d.update(rig=42)),
                         ("idgarbage", lambda d: d.update(rig_identity="garbage")),
                         ("norig", lambda d: d.pop("rig"))):
        f = result(name, change)
        out.append(Case("--params result.json", ("simulate", "--params", f, "--cycles", "1"),
                        (Path(f).name,)))
    bands = ("predict", "--freqs", "3:3:1", "--cycles", "1", "--bands", "5", "--params")
    toml = tmp / "plain.toml"
    toml.write_text('"air.pipe_A" = 0.01\n')
    out.append(Case("--params result.json", (*bands, str(toml)), ("plain.toml",)))
    for name, change in (
            ("se-text", lambda d: d["parameters"]["air.pipe_A"].update(std_error="big")),
            ("se-negative", lambda d: d["parameters"]["air.pipe_A"].update(std_error=-1.0)),
            ("no-corr", lambda d: d.pop("correlation")),
            ("corr-shape", lambda d: d["correlation"].update(matrix=[[1.0]]))):
        f = result(name, change)
        out.append(Case("--params result.json", (*bands, f), (Path(f).name,)))
    for text in ("", "# nothing set\n"):
        f = tmp / f"empty{len(text)}.toml"
        f.write_text(text)
        out.append(Case("--params TOML", ("simulate", "--params", str(f), "--cycles", "1"),
                        (f.name,)))
    loop = tmp / "loop"
    loop.mkdir()
    (loop / "osc-B-50Hz.csv").symlink_to(loop / "osc-B-50Hz.csv")
    shutil.copy(FORMATS / "csv" / "osc-B-50Hz.toml", loop / "osc-B-50Hz.toml")
    out.append(Case("CSV recording", ("inspect", str(loop / "osc-B-50Hz.toml")),
                    ("osc-B-50Hz.toml",)))
    link = tmp / "self.csv"
    link.symlink_to(link)
    out.append(Case("output path", ("simulate", "--cycles", "1", "--out", str(link)),
                    ("--out",)))
    out.append(Case("output path", ("simulate", "--cycles", "1", "--out", str(tmp / "s.png"),
                                    "--plot", str(tmp / "s.png")), ("--out", "--plot")))
    out.append(Case("command-line flags", ("synth", "--name", "../../x", "--out",
                                           str(tmp / "syn")), ("--name",)))
    for cmd, names in ((("poles", "--count", "0"), ("--count",)),
                       (("timing", "--freq", "7", "--transition-time", "1s"),
                        ("--transition-time",)),
                       (("simulate", "--amplitude", "65 C", "--cycles", "1"), ("--amplitude",)),
                       (("force", "--forces", "0:1e12:3"), ("--forces",)),
                       (("bode", "--freqs", "1:10:100000000"), ("--freqs",)),
                       (("poles", "--param", "fluid.viscosity=1e308"), ("--param",))):
        out.append(Case("command-line flags", cmd, names))
    return out


def _command_cases(tmp: Path) -> list[Case]:
    """Flags that duplicate a spec key or a range, flags a command does not use, values given
    twice, results a fit cannot have written, outputs that cannot be what the command writes,
    rig files at odds with themselves (two paths of one name, a valve marked twice or on no
    segment, a fitting whose diameters or keys contradict its kind)."""
    out = []

    def flag(argv: tuple[str, ...], *names: str) -> None:
        out.append(Case("command-line flags", argv, names))

    for cmd, name, values in (
            (("convergence",), "--max-factor", ("0", "-1", "100", "1.5")),
            (("convergence", "--chain", "thesis-table-3.3"), "--max-lumps",
             ("0", "100000", "-3")),
            (("convergence",), "--band", ("nan", "-5", "0", "inf", "1e9")),
            (("timing",), "--freq", ("1e-4", "1e6", "1e-300")),
            (("simulate",), "--freq", ("1e-6", "1e9")),
            (("synth", "--out", str(tmp / "syn")), "--seed", ("-1", "1.5", str(2**33))),
            (("synth", "--out", str(tmp / "syn")), "--displacement-noise", ("5", "-0.1", "nan")),
            (("fit",), "--multistart", ("-1", "1e9", "x")),
            (("fit",), "--profile", ("-1", "1000")),
            (("fit",), "--jobs", ("-2", "100000")),
            (("sweep", "nosuch.toml"), "--jobs", ("-2", "-1")),
            (("predict",), "--bands", ("0", "1", "1e9", "abc")),
            (("predict",), "--cycles", ("0", "-4")),
            (("force",), "--cycles", ("0", "1e9")),
            (("simulate",), "--points-per-cycle", ("7", "1e9", "1000001")),
            (("simulate",), "--duration", ("1e9",))):
        for v in values:
            flag((*cmd, name, v), name)
    for cmd in ("bode", "predict"):
        for rng in ("1e-300:1:5", "1:1e300:5", "1e-9:1:3", "1:1e12:3"):
            flag((cmd, "--freqs", rng), "--freqs")
    flag(("predict", "--freqs", "0:9:9"), "--freqs")
    for pattern in ("offset25", "onset50-AB"):
        flag(("synth", "--out", str(tmp / "syn"), "--pattern", pattern, "--transition-time",
              "1h"), "--transition-time")
    flag(("synth", "--out", str(tmp / "syn"), "--amplitude", "65 C"), "--amplitude")
    flag(("synth", "--out", str(tmp / "syn"), "--cycles", "1e9"), "--cycles")
    exp = str(ROOT / "measurements" / "lab" / "osc-A-50Hz.toml")
    for extra in (("--param", "air.pipe_A=0.01"), ("--params", "x.json"),
                  ("--set", "fluid.viscosity=0.03 Pa*s"), ("--drive", "recorded")):
        flag(("inspect", exp, *extra), extra[0])
    for cmd in (("simulate", "--cycles", "1"), ("bode",), ("poles",), ("timing",)):
        flag((*cmd, "--param", "air.pipe_A=0.01", "--param", "air.pipe_A=0.02"), "--param")
        flag((*cmd, "--set", "fluid.viscosity=0.03 Pa*s", "--param", "fluid.viscosity=0.04"),
             "--param", "--set")
        flag((*cmd, "--params", ""), "--params")
        flag((*cmd, "--rig", ""), "--rig")
    for cmd in (("simulate", "--cycles", "1"), ("timing",),
                ("synth", "--out", str(tmp / "syn"), "--pattern", "offset25")):
        flag((*cmd, "--transition-time", "30 ms", "--param", "valves.transition_time=0.04"),
             "--transition-time", "--param")
    for pattern in ("offset25", "onset50", "offset25-AB", "duty:B=0.2-0.45,A=0.7-0.95"):
        flag(("simulate", "--cycles", "1", "--pattern", pattern, "--solver", "modal"),
             "--solver")
    for pattern in ("one-sided-A", "one-sided-B"):
        flag(("force", "--pattern", pattern), "--pattern")
        flag(("predict", "--pattern", pattern), "--pattern")
    sweep = tmp / "sweep.toml"
    sweep.write_text(SWEEP.format(method="grid", extra="", params='"air.pipe_A" = [0.01]'))
    for address in ("tcp://127.0.0.1:1", "127.0.0.1:1", "tcp://nohost.invalid:8786",
                    "tcp://:8786"):
        flag(("sweep", str(sweep), "--out", str(tmp / "sw"), "--scheduler", address),
             "--scheduler")
        flag(("fit", "--out", str(tmp / "fit"), "--scheduler", address), "--scheduler")

    for cmd in (("timing", "--freq", "7"), ("force", "--freq", "3", "--forces", "0:10:2"),
                ("predict", "--freqs", "3:3:1", "--pattern", "offset25")):
        for v in ("0.2", "0.4", "1.0"):
            flag((*cmd, "--param", f"valves.transition_time={v}"), "valves.transition_time")
    for extra in (("--max-factor", "3"), ("--band", "100"), ("--valves", "A-open"),
                  ("--rig", "nasser2000-single-ended"), ("--set", "fluid.viscosity=1 Pa*s")):
        flag(("convergence", "--chain", "thesis-table-3.3", *extra), extra[0])
    flag(("convergence", "--max-lumps", "3"), "--max-lumps")
    flag(("simulate", "--model", "two-stage", "--solver", "idas", "--pattern", "offset25",
          "--cycles", "1"), "--solver")
    flag(("rig", "show", "nasser2000-single-ended", "--rig", "nasser2000-double-ended"),
         "--rig")
    for cmd in (("poles",), ("bode",), ("rig", "show")):
        flag((*cmd, "--set", "stack.max_voltage=150 V", "--set", "stack.max_voltage=160 V"),
             "--set")
    for cmd in (("rig", "show"), ("inspect", exp, "--simulate")):
        flag((*cmd, "--set", "fluid.viscosity=0.38"), "--set")
    for name, v in (("--current-noise", "1e9A"), ("--current-offset", "1e6A"),
                    ("--mains-amplitude", "1e6A"), ("--vibrometer-range", "1e9m")):
        flag(("synth", "--out", str(tmp / "syn"), name, v), name)
    for v in ("fluid.vapour_pressure=1 MPa", "fluid.vapour_pressure=2 kPa",
              "stack.control=voltage"):
        flag(("poles", "--param", v), v.split("=")[0])
    flag(("poles", "--params", str(tmp)), "--params")
    for v in ("fluid.viscosity=0,38 Pa*s", "cylinder.initial_offset=1 mil",
              "fluid.density=870,5 kg/m^3"):
        flag(("poles", "--set", v), "decimal comma", "not one pzh knows")
    rig_text = (ROOT / "pzh" / "rigs" / "nasser2000-double-ended.toml").read_text()
    tee = '{ D = "10 mm", L = "3.5 mm", K = 0.5 }'  # CC1, the pump path's 10 mm tee
    for change, names in ((('[[paths]]\nname = "A"', '[[paths]]\nname = "B"'), ("paths",)),
                          ((', valve = "A" }', " }"), ("valve 'A'",)),
                          ((', valve = "A" }', ', valve = "B" }'), ("valve 'B'",)),
                          *(((tee, tee.replace(" }", f", fittings = [{{ {fit} }}] }}")),
                             ("components['CC1'].segments[0]", "fittings[0]"))
                            for fit in ('kind = "contraction", D2 = "12 mm"',
                                        'kind = "expansion", D2 = "5 mm"',
                                        'kind = "contraction", D2 = "10 mm"',
                                        'kind = "bend", angle = 90',
                                        'kind = "expansion"'))):
        f = tmp / f"rig-{len(out)}.toml"
        assert change[0] in rig_text, change
        f.write_text(rig_text.replace(*change, 1))
        out.append(Case("rig file", ("poles", "--rig", str(f)), names))
    for freqs, names in (("[0.0]", ("freq_hz[0]", "greater than 0")),
                         ("[]", ("at least 1 item",)), ("[5.0, -1]", ("freq_hz[1]",))):
        f = tmp / f"freqs-{len(out)}.toml"
        f.write_text(SWEEP.format(method="grid", extra="", params='"air.pipe_A" = [0.01]')
                     .replace("freq_hz = 5.0", f"freq_hz = {freqs}"))
        out.append(Case("sweep spec", ("sweep", str(f), "--out", str(tmp / "sw")), names))
    for choices in ('["linear", "polytropic"]', '["unsteady"]'):
        f = tmp / f"choice-{len(out)}.toml"
        key = "fluid.air_law" if "linear" in choices else "fluid.line_friction"
        f.write_text(SWEEP.format(method="grid", extra="", params=f'"{key}" = {choices}'))
        out.append(Case("sweep spec", ("sweep", str(f), "--out", str(tmp / "sw")),
                        ("is a choice, not a number",)))
    for other in (ROOT / "identification" / "lab.toml", ROOT / "identification" / "caseII.toml",
                  FORMATS / "csv" / "osc-B-50Hz.toml"):
        out.append(Case("sweep spec", ("sweep", str(other), "--out", str(tmp / "sw")),
                        ("not a sweep spec",)))
    f = tmp / "nan-value.toml"
    f.write_text(SWEEP.format(method="grid", extra="", params='"air.pipe_A" = [0.007, nan]'))
    out.append(Case("sweep spec", ("sweep", str(f), "--out", str(tmp / "sw")),
                    ("pipe_A[1]: must be a finite number",)))
    for extra in ("samples = 8", "levels = 4"):
        f = tmp / f"grid-{extra[:3]}.toml"
        f.write_text(SWEEP.format(method="grid", extra=extra, params='"air.pipe_A" = [0.01]'))
        out.append(Case("sweep spec", ("sweep", str(f), "--out", str(tmp / "sw")),
                        (extra.split()[0],)))
    src = FORMATS / "csv"
    shutil.copy(src / "osc-B-50Hz.csv", tmp / "osc-B-50Hz.csv")
    base = (src / "osc-B-50Hz.toml").read_text()
    for old, new in (('column = "x_um"', 'column = "current_mA"'),
                     ('column = "time_s"', 'column = "current_mA"')):
        f = tmp / f"two-roles-{len(out)}.toml"
        f.write_text(base.replace(old, new, 1))
        out.append(Case("experiment file", ("inspect", str(f)), ("columns.",)))
    for delim in (";", "\\t"):
        f = tmp / f"delim-{len(out)}.toml"
        f.write_text(base + f'\n[csv]\ndelimiter = "{delim}"\n')
        out.append(Case("CSV recording", ("inspect", str(f)), ("csv.delimiter = ','",)))

    good = json.loads((ROOT / "identification" / "results" / "lab" / "result.json").read_text())
    good["rig"] = str((ROOT / "identification" / "results" / "lab" / good["rig"]).resolve()) \
        if good["rig"].endswith(".toml") else good["rig"]

    def result(name: str, change) -> str:
        doc = json.loads(json.dumps(good))
        change(doc)
        f = tmp / f"{name}.json"
        f.write_text(json.dumps(doc, allow_nan=True))
        return str(f)

    first = next(iter(good["parameters"]))
    lag = [k for k in good["parameters"] if k.startswith("drive.")] or [first]
    for name, change in (
            ("failed", lambda d: d.update(status="failed")),
            ("status42", lambda d: d.update(status=42)),
            ("noparams", lambda d: d.update(parameters={})),
            ("lagnan", lambda d: d["parameters"][lag[0]].update(estimate=math.nan)),
            ("laginf", lambda d: d["parameters"][lag[-1]].update(estimate=math.inf)),
            ("lagtext", lambda d: d["parameters"][lag[0]].update(estimate="0.2 ms"))):
        f = result(name, change)
        for cmd in (("simulate", "--cycles", "1"), ("bode",), ("poles",)):
            out.append(Case("--params result.json", (*cmd, "--params", f), (Path(f).name,)))
    bands = ("predict", "--freqs", "3:3:1", "--cycles", "1", "--bands", "5", "--params")
    for name, change in (
            ("corr2", lambda d: d["correlation"].update(
                matrix=[[2.0] * len(row) for row in d["correlation"]["matrix"]])),
            ("corr-diag", lambda d: d["correlation"].update(
                matrix=[[0.5 if i == j else 0.0 for j in range(len(row))]
                        for i, row in enumerate(d["correlation"]["matrix"])]))):
        f = result(name, change)
        out.append(Case("--params result.json", (*bands, f), (Path(f).name,)))

    for name in ("failed", "lagnan", "noparams"):
        folder = tmp / f"report-{name}"
        folder.mkdir()
        shutil.copy(tmp / f"{name}.json", folder / "result.json")
        out.append(Case("output path", ("report", str(folder)), ("result.json",)))
    for cmd in (("simulate", "--cycles", "1"), ("bode",), ("predict", "--freqs", "3:3:1"),
                ("convergence", "--chain", "thesis-table-3.3"),
                ("force", "--forces", "0:10:2")):
        for target in ("", str(tmp / "folder") + "/", str(tmp / "p.png"),
                       str(tmp / "p.json")):
            out.append(Case("output path", (*cmd, "--out", target), ("--out",)))
    # a --set that leaves the rig at odds with itself or with the drive: named as --set
    sim = ("simulate", "--cycles", "1", "--out", str(tmp / "s.csv"))
    for extra, name in ((("--set", "cylinder.kind=single-ended"), "--set cylinder.kind"),
                        (("--set", "stack.control=voltage", "--amplitude", "6.5mC"),
                         "--set stack.control"),
                        (("--amplitude", "100V"), "stack.control"),
                        (("--set", "stack.control=voltage", "--amplitude", "500V"),
                         "--amplitude")):
        out.append(Case("command-line flags", (*sim, *extra), (name,)))
    return out


def _flag_cases() -> list[Case]:
    out = []
    for flag, vals in (("--freq", ("0", "-1", "nan", "inf", "abc", "", "1e400")),
                       ("--cycles", ("0", "-1", "nan", "inf", "abc", "1e12")),
                       ("--duration", ("0", "-1", "nan", "abc")),
                       ("--amplitude", ("6.5 mA", "-6.5 mC", "0 mC", "abc", "nan mC", "6.5")),
                       ("--transition-time", ("-50 ms", "50 Hz", "abc", "nan s")),
                       ("--points-per-cycle", ("0", "3", "-2", "abc")),
                       ("--set", ("fluid.viscosity=-1", "fluid.viscosity=30 ms",
                                  "fluid.viscosity", "nosuch.key=3", "fluid.air_fraction=1.5",
                                  "stack.stiffness=abc", "=3")),
                       ("--pattern", ("one-sided-C", "duty:B=0.9-0.1", "")),
                       ("--solver", ("fast",)), ("--rig", ("no-such-rig", "missing.toml"))):
        for v in vals:
            out.append(Case("command-line flags", ("simulate", flag, v, "--cycles", "1")
                            if flag not in ("--cycles", "--duration") else
                            ("simulate", flag, v),
                            (flag, "argument") + ((v,) if flag == "--rig" else ())))
    for cmd in (("predict", "--freqs", "5:1:3"), ("predict", "--freqs", "1:5:0"),
                ("predict", "--freqs", "abc"), ("bode", "--freqs", "0:10:3"),
                ("bode", "--valves", "half"), ("bode", "--input", "flow:nowhere"),
                ("timing", "--freq", "-3"), ("report", "/no/such/folder"),
                ("synth", "--noise", "-1"), ("synth", "--rate", "0"), ("nosuch",),
                ("simulate", "--cycles", "1", "--duration", "1")):
        out.append(Case("command-line flags", cmd, cmd[1:] + ("argument", "invalid")))
    return out


@pytest.fixture(scope="module")
def cases(tmp_path_factory) -> list[Case]:
    t = tmp_path_factory.mktemp("bad")
    made = []
    for name, make in (("params-toml", _params_toml_cases), ("params-json", _params_json_cases),
                       ("exp", _experiment_cases), ("csv", _csv_cases),
                       ("bin", _binary_cases), ("spec", _spec_cases), ("sweep", _sweep_cases),
                       ("rig", _rig_cases), ("out", _output_cases),
                       ("report", _report_cases), ("probe", _probe_cases),
                       ("other-kind", _other_kind_cases),
                       ("command", _command_cases)):
        d = t / name
        d.mkdir()
        made += make(d)
    return _param_cases() + _flag_cases() + made


def test_every_bad_input_is_refused_in_one_line(cases, capsys):
    """All generated cases at once (at least 1 500, at least 50 per entry point): exit code 2,
    one line on stderr naming the flag or file and the fix, no traceback, nothing run."""
    per_entry: dict[str, int] = {}
    for case in cases:
        per_entry[case.entry] = per_entry.get(case.entry, 0) + 1
    assert len(cases) >= 1500, len(cases)
    assert min(per_entry.values()) >= 50, per_entry
    assert_refused(cases, capsys)
