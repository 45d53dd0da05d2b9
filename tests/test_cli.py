"""The pzh command as a user runs it."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd

from pzh.cli import main


def test_simulate_writes_csv_and_plot(tmp_path, capsys):
    out, png = tmp_path / "sim.csv", tmp_path / "sim.png"
    rc = main(["simulate", "--pattern", "one-sided-B", "--freq", "30", "--cycles", "2",
               "--out", str(out),
               "--plot", str(png), "--set", "fluid.viscosity=0.1 Pa*s"])
    assert rc == 0
    df = pd.read_csv(out)
    assert {"time_s", "xc_um", "charge_mC", "voltage_V"} <= set(df.columns)
    assert abs(df.time_s.iloc[-1] - 2 / 30) < 1e-9
    assert abs(df.charge_mC.max() - 6.5) < 1e-9
    assert np.ptp(df.xc_um) > 10
    assert png.stat().st_size > 10_000
    assert "peak-to-peak" in capsys.readouterr().out


def test_simulate_amplitude_and_duration(tmp_path):
    out = tmp_path / "a.csv"
    assert main(["simulate", "--freq", "10", "--duration", "0.15", "--amplitude", "2 mC",
                 "--pattern", "one-sided-A", "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert abs(df.time_s.iloc[-1] - 0.15) < 1e-9
    assert abs(df.charge_mC.max() - 2.0) < 1e-9
    # valve A open: the piston moves towards side B (negative x_c) while the stack pushes
    assert df.xc_um.min() < -5 and df.xc_um.max() < 1


def test_default_simulate_is_offset25_pumping(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate"]) == 0
    out = capsys.readouterr().out
    assert "offset25-BA at 3 Hz" in out and "displacement per cycle" in out
    df = pd.read_csv(tmp_path / "out" / "simulate.csv")
    assert abs(df.time_s.iloc[-1] - 1.0) < 1e-9  # 3 cycles at 3 Hz
    assert df.xc_um.iloc[-1] > 50  # BA: towards side A
    assert (tmp_path / "out" / "simulate.png").stat().st_size > 10_000


def test_two_stage_method_and_transition_time(tmp_path, capsys):
    assert main(["simulate", "--method", "two-stage", "--pattern", "onset50-AB",
                 "--transition-time", "20ms", "--out", str(tmp_path / "b.csv"),
                 "--plot", str(tmp_path / "b.png")]) == 0
    df = pd.read_csv(tmp_path / "b.csv")
    assert df.xc_um.iloc[-1] < -50  # AB: towards side B


def test_transition_time_too_long_for_the_frequency(capsys):
    assert main(["simulate", "--freq", "5", "--transition-time", "0.2 s"]) == 2
    assert "longer than half a period" in capsys.readouterr().err


def test_bad_set_key_exits_2_with_message(capsys):
    assert main(["simulate", "--set", "fluid.viscocity=1 Pa*s"]) == 2
    err = capsys.readouterr().err
    assert "fluid.viscocity" in err and "fluid.viscosity" in err


def test_bad_amplitude_unit(capsys):
    assert main(["simulate", "--amplitude", "6.5 V"]) == 2
    assert "--amplitude" in capsys.readouterr().err


def test_rig_show_prints_lumps_and_volumes(capsys):
    assert main(["rig", "show"]) == 0
    out = capsys.readouterr().out
    assert "B/SPB[4/4]" in out and "total volume per path" in out and "fn_Hz" in out


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "pzh.cli", "rig", "list"], capture_output=True,
                       text=True, check=True)
    assert "nasser2000-single-ended" in r.stdout


def test_bode_writes_the_documented_columns(tmp_path, capsys):
    out = tmp_path / "b.csv"
    assert main(["bode", "--freqs", "1:500:40", "--out", str(out),
                 "--plot", str(tmp_path / "b.png")]) == 0
    df = pd.read_csv(out)
    assert list(df.columns) == ["freq_hz", "mag_um_per_mC", "phase_deg"]
    assert len(df) == 40 and df.mag_um_per_mC.iloc[0] > df.mag_um_per_mC.iloc[-1]
    assert "bandwidth" in capsys.readouterr().out


def test_bode_bad_freqs(capsys):
    assert main(["bode", "--freqs", "100:10:5"]) == 2
    assert "--freqs" in capsys.readouterr().err


def test_poles_and_chain_convergence(tmp_path, capsys):
    assert main(["poles", "--count", "3"]) == 0
    assert "f_n [Hz]" in capsys.readouterr().out
    out = tmp_path / "c.csv"
    assert main(["convergence", "--chain", "thesis-table-3.3", "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert list(df.columns) == ["lumps", "slowest_pole_hz", "change_pct"] and len(df) == 20
    assert "change under 1 %: 11" in capsys.readouterr().out


def test_rig_convergence_cli(capsys):
    assert main(["convergence", "--max-factor", "2"]) == 0
    assert "recommendation" in capsys.readouterr().out


def test_synth_then_inspect(tmp_path, capsys):
    assert main(["synth", "--pattern", "onset50", "--freq", "4", "--cycles", "2",
                 "--rate", "2kHz", "--param", "air.pipe_A=0.02", "--name", "s",
                 "--out", str(tmp_path)]) == 0
    truth = json.loads((tmp_path / "s.truth.json").read_text())
    assert truth["params"]["air.pipe_A"] == 0.02 and truth["synthetic"] is True
    assert truth["command"].startswith("pzh synth")
    assert main(["inspect", str(tmp_path / "s.toml"), "--plot", str(tmp_path / "s.png")]) == 0
    out = capsys.readouterr().out
    assert "displacement per cycle" in out and "charge drift" in out
    assert (tmp_path / "s.png").stat().st_size > 10_000


def test_inspect_bundled_case_ii(capsys, tmp_path):
    from pathlib import Path

    f = Path(__file__).resolve().parents[1] / "measurements" / "caseII" / "offset25-BA-3Hz.toml"
    assert main(["inspect", str(f), "--plot", str(tmp_path / "i.png")]) == 0
    assert "offset25" in capsys.readouterr().out


def test_bad_experiment_file(tmp_path, capsys):
    f = tmp_path / "e.toml"
    f.write_text('[experiment]\ncsv = "nope.csv"\nkind = "pumping"\npattern = "offset25"\n'
                 '[columns]\ntime = { column = "t", unit = "s" }\n'
                 'charge = { column = "q", unit = "mC" }\n'
                 'displacement = { column = "x", unit = "um" }\n')
    assert main(["inspect", str(f)]) == 2
    assert "nope.csv: no such file" in capsys.readouterr().err


def test_simulate_and_inspect_take_the_fitted_parameters(tmp_path, capsys):
    """--params result.json reaches every fitted value (per-group air, losses, the transition
    time), which --set cannot: the recorded default fit's pumping differs from the rig's."""
    res = "identification/results/caseII-default.result.json"
    outs = []
    for extra in ([], ["--params", res]):
        out = tmp_path / f"s{len(outs)}.csv"
        assert main(["simulate", "--pattern", "offset25", "--freq", "3", "--cycles", "2",
                     "--out", str(out), "--plot", str(tmp_path / "s.png"), *extra]) == 0
        df = pd.read_csv(out)
        outs.append(np.interp(np.linspace(0, 2 / 3, 401), df.time_s, df.xc_um))
    assert np.abs(outs[0] - outs[1]).max() > 5  # 0.001 % air against the fitted 0.9-2.4 %
    assert main(["inspect", "measurements/caseII/osc-B-30Hz.toml", "--simulate",
                 "--params", res, "--plot", str(tmp_path / "i.png")]) == 0
    capsys.readouterr()
    assert main(["simulate", "--params", str(tmp_path / "none.json")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_param_reaches_the_linear_analysis(capsys):
    """--param sets a model parameter by its fit-spec name in bode and poles: more air in
    pipe A softens the closed side, so the slowest pole falls and the DC gain rises (B open);
    an unknown name is one line listing the names."""
    def slowest(extra):
        assert main(["poles", "--count", "1", *extra]) == 0
        return float(capsys.readouterr().out.splitlines()[-1].split()[0])

    def dc(extra):
        assert main(["bode", "--freqs", "1:300:20", *extra]) == 0
        return float(capsys.readouterr().out.split("DC gain ")[1].split()[0])

    air = ["--param", "air.pipe_A=0.02"]
    assert slowest(air) < 0.9 * slowest([])
    assert dc(air) > 1.2 * dc([])
    assert main(["poles", "--param", "air.pipe_Q=0.02"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--param: 'air.pipe_Q' is not a parameter of rig" in err
    assert "air.pipe_A" in err


def test_params_toml_file_and_the_renamed_method_flag(tmp_path, capsys):
    """A TOML file of NAME = VALUE is a parameter set like a fit's result.json; --param
    after it wins. The old --method flag still works and says it is now --model."""
    f = tmp_path / "p.toml"
    f.write_text('"air.pipe_A" = 0.5\n')
    assert main(["poles", "--count", "1", "--params", str(f), "--param",
                 "air.pipe_A=0.02"]) == 0
    via_file = capsys.readouterr().out.splitlines()[-1]
    assert main(["poles", "--count", "1", "--param", "air.pipe_A=0.02"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == via_file
    f.write_text('"air.pipe_A" = "lots"\n')
    assert main(["poles", "--params", str(f)]) == 2
    assert "air.pipe_A = 'lots' is not a number" in capsys.readouterr().err
    assert main(["simulate", "--method", "dae", "--cycles", "1", "--out", str(tmp_path / "s.csv"),
                 "--plot", str(tmp_path / "s.png")]) == 0
    captured = capsys.readouterr()
    assert "--method is now --model" in captured.err and "model dae" in captured.out


def test_inspect_simulates_a_lab_recording_as_the_fit_does(tmp_path, capsys, monkeypatch):
    """inspect --simulate takes a noisy current's square-wave estimate as the drive (the
    fit's rule): with the recorded lab fit's parameters the residual is at the noise level;
    with the rig's defaults it is far above. The figure goes under out/, not the data."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    exp = root / "measurements" / "lab" / "osc-B-50Hz.toml"
    res = root / "identification" / "results" / "lab" / "result.json"
    monkeypatch.chdir(tmp_path)
    ratios = []
    for extra in (["--params", str(res)], []):
        assert main(["inspect", str(exp), "--simulate", *extra]) == 0
        out = capsys.readouterr().out
        assert "drive 'current-fit'" in out
        ratios.append(float(out.split(" um = ")[1].split("x the noise")[0]))
    assert ratios[0] < 1.3 and ratios[1] > 5
    assert (tmp_path / "out" / "inspect-osc-B-50Hz.png").exists()


def test_simulate_says_where_the_drive_passes_the_amplifier(tmp_path, capsys):
    """6.5 mC at 50 Hz on the stiff default rig spans more than the stack's 170 V range
    (-20 to 150 V, fig. 2.13) at any bias (the blocked capacitance against the pressure adds
    to Q/C): a warning, not a refusal."""
    assert main(["simulate", "--pattern", "one-sided-B", "--freq", "50", "--cycles", "2",
                 "--out", str(tmp_path / "s.csv"), "--plot", str(tmp_path / "s.png")]) == 0
    out = capsys.readouterr().out
    span = float(out.split(" V p-p")[0].rsplit(", ", 1)[1])
    assert span > 170 and "more than the 170 V of the stack's range -20..150 V" in out


def test_a_uniform_air_override_says_what_it_replaces():
    """Seen as a user sees it (a fresh process: pytest records warnings itself)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "pzh.cli", "poles", "--count", "1", "--set",
                        "fluid.air_fraction=0.01"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0
    assert r.stderr.startswith("pzh: warning: --set fluid.air_fraction=0.01 is the air of every")
    assert "(A/SPA)" in r.stderr and "--param air.GROUP=VALUE" in r.stderr
    assert r.stderr.count("\n") == 1


def test_a_default_output_in_the_way_is_refused_before_the_work(tmp_path, capsys, monkeypatch):
    """A file where a default output folder goes (out/, out/fit-NAME, out/sweep-NAME) is
    refused before anything runs, naming the default and the flag that gives another."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(tmp_path)
    Path("out").write_text("")
    rc = main(["inspect", str(root / "measurements" / "formats" / "csv" / "osc-B-50Hz.toml")])
    err = capsys.readouterr().err
    assert rc == 2 and "(the default; give --plot FILE" in err, err
    Path("out").unlink()
    Path("out").mkdir()
    Path("out/fit-lab").write_text("")
    rc = main(["fit", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--out out/fit-lab (the default; give --out FOLDER" in err, err
    assert Path("out/fit-lab").read_text() == ""


def test_simulate_drives_a_voltage_controlled_stack_by_voltage(tmp_path, capsys):
    """With stack.control = "voltage" the triangular drive is a voltage: the stack's voltage
    in the run spans the --amplitude given, from 0 V."""
    out = tmp_path / "v.csv"
    rc = main(["simulate", "--pattern", "one-sided-B", "--freq", "50", "--cycles", "2",
               "--set", "stack.control=voltage", "--amplitude", "100V", "--out", str(out),
               "--plot", str(tmp_path / "v.png")])
    printed = capsys.readouterr().out
    assert rc == 0
    assert "triangular voltage 100 V p-p" in printed
    assert "100.0 V p-p" in printed, printed


def test_a_drive_frequency_flag_takes_a_unit(tmp_path, capsys):
    """--freq is a number of Hz or a frequency with its unit: 180 rpm is 3 Hz (a turn a
    cycle, not 2 pi radians), 0.005 kHz is 5 Hz."""
    for given, hz in (("180rpm", "3"), ("0.005 kHz", "5"), ("7", "7")):
        assert main(["simulate", "--pattern", "one-sided-B", "--freq", given, "--cycles", "1",
                     "--out", str(tmp_path / "s.csv"), "--plot", str(tmp_path / "s.png")]) == 0
        assert f"p-p at {hz} Hz" in capsys.readouterr().out
