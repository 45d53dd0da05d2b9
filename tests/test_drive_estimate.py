"""The drive estimated from a noisy shunt current (thesis sec. 5.4.1, fig. 5.3-5.5)."""

import os

import numpy as np
import pytest

from pzh.amplifier import estimate_square_drive
from pzh.conditioning import charge_from_current, triangle

Q_PP = 6.5e-3


def _shunt(freq: float, cycles: int, noise: float, rng, rate: float = 10e3,
           delay: float = 0.0123, offset: float = 0.015):
    """A square current of level 2 Q_pp f sampled as a DAQ would: each sample the mean over
    its cell (the steps fall inside samples), white noise and an offset."""
    t = np.arange(int(round(cycles * rate / freq))) / rate
    dt = 1.0 / rate
    q_hi = Q_PP * triangle(freq * (t + 0.5 * dt - delay))
    q_lo = Q_PP * triangle(freq * (t - 0.5 * dt - delay))
    i = (q_hi - q_lo) / dt + offset + rng.normal(0.0, noise, t.size)
    return t, i, Q_PP * triangle(freq * (t - delay))


@pytest.mark.parametrize("freq, cycles", [(3.0, 6), (50.0, 20)])
def test_standard_errors_match_the_spread_of_repeated_recordings(freq, cycles):
    """24 recordings (40 with ``PZH_FULL=1``) with 400 mA rms at 10 kHz, the time constant
    held (at 0): the stated standard errors of the level and the delay are within 0.6-1.6 of
    the estimates' spread (the delay's 0.4-1.6 at 3 Hz, where its floor is conservative),
    the level is unbiased, and the level's error is sigma / (I0 sqrt N) (7 % at 3 Hz over 6
    cycles, 1 % at 50 Hz over 20)."""
    rng = np.random.default_rng(7)
    amp, amp_se, dly, dly_se = [], [], [], []
    n_rec = 40 if os.environ.get("PZH_FULL") == "1" else 24
    for _ in range(n_rec):
        t, i, _ = _shunt(freq, cycles, 0.4, rng)
        # the amplifier's time constant known (here none), as a fit holds it at the pooled
        # value: the delay's error is then the one a fit takes as its prior
        d = estimate_square_drive(t, i, freq, time_constant=0.0)
        amp.append(d.charge_pp)
        amp_se.append(d.charge_pp_se)
        dly.append(d.delay)
        dly_se.append(d.delay_se)
    T = 1.0 / freq
    amp = np.array(amp)
    dly = np.mod(np.array(dly) - 0.0123 + 0.5 * T, T) - 0.5 * T + 0.0123  # one period
    theory = 0.4 / (2 * freq * Q_PP * np.sqrt(t.size))
    assert np.mean(amp_se) / Q_PP == pytest.approx(theory, rel=0.2)
    assert 0.6 < np.std(amp) / np.mean(amp_se) < 1.6
    assert abs(np.mean(amp) / Q_PP - 1) < 3 * theory / np.sqrt(n_rec)
    # the delay's error is the step-location floor at low signal-to-noise: conservative, by
    # about 2 at 3 Hz with 400 mA (measured 0.49), never an understatement
    assert (0.4 if freq < 10 else 0.6) < np.std(dly) / np.mean(dly_se) < 1.6
    assert abs(np.mean(dly) - 0.0123) < 3 * np.std(dly) / np.sqrt(n_rec)


def test_the_estimate_keeps_the_random_walk_out_of_the_charge():
    """6 cycles at 3 Hz, 400 mA rms: the integrated current (offset and drift removed as
    fig. 5.5-5.6) wanders from the true charge by several percent of the stroke; the charge
    of the estimated square wave is within its stated level error of the truth everywhere."""
    rng = np.random.default_rng(3)
    t, i, q_true = _shunt(3.0, 6, 0.4, rng)
    q_int, _ = charge_from_current(t, i, 3.0)
    d = estimate_square_drive(t, i, 3.0)
    walk = np.abs(q_int - q_true).max() / Q_PP
    fitted = np.abs(d.charge(t) - q_true).max() / Q_PP
    assert walk > 0.03
    assert fitted < 3 * d.relative_se + 0.01
    assert fitted < walk / 2
    assert d.misfit < 2.0


def test_misfit_says_when_the_amplifier_is_not_a_square_current_source_through_a_lag():
    """A current amplifier with a 1 ms first-order lag (its step response, by a discrete
    filter, not the estimator's formula) is a lagged square source: its time constant is
    found and the cycle-averaged residual is at the noise; a sine drive leaves it far above
    the noise, at 70 Hz too (70 Hz at 10 kHz: no whole number of samples a period)."""
    rng = np.random.default_rng(5)
    freq, rate = 10.0, 10e3
    t, i, _ = _shunt(freq, 10, 0.1, rng, rate=rate)
    assert estimate_square_drive(t, i, freq).misfit < 1.5
    from scipy.signal import lfilter

    _, clean, _ = _shunt(freq, 11, 0.0, rng, rate=rate, offset=0.0)
    a = np.exp(-1 / (rate * 1e-3))
    lagged = lfilter([1 - a], [1, -a], clean)[-t.size:]  # the filter's start-up gone
    d = estimate_square_drive(t, lagged + rng.normal(0.0, 0.1, t.size), freq)
    assert d.misfit < 1.5
    assert abs(d.time_constant - 1e-3) < 3 * d.time_constant_se
    assert d.time_constant_se < 0.1e-3
    for f in (freq, 70.0):
        tt = np.arange(int(10 * rate / f)) / rate
        sine = 2 * np.pi * f * Q_PP / 2 * np.sin(2 * np.pi * f * tt) \
            + rng.normal(0, 0.1, tt.size)
        assert estimate_square_drive(tt, sine, f).misfit > 3


def test_the_lagged_charge_is_the_lag_of_the_ideal_one():
    """:class:`AmplifierDrive`'s closed form against a first-order filter of the ideal
    square current at 1 MHz, integrated by the trapezoidal rule: within 2e-5 of the stroke
    after the filter's start-up has died away; away from the corners the charge is the
    triangle delayed by the time constant."""
    from scipy.signal import lfilter

    from pzh.drives import AmplifierDrive

    f, tau, rate = 10.0, 0.3e-3, 1e6
    t = np.arange(int(5 * rate / f)) / rate
    i = np.gradient(AmplifierDrive(f, Q_PP, 0.0).charge(t), t)
    a = np.exp(-1 / (rate * tau))
    il = lfilter([1 - a], [1, -a], i)
    q = np.concatenate([[0.0], np.cumsum(0.5 * (il[1:] + il[:-1])) / rate])
    exact = AmplifierDrive(f, Q_PP, 0.0, tau).charge(t)
    late = t > 2 / f
    err = q[late] - exact[late]
    assert np.abs(err - err.mean()).max() < 2e-5 * Q_PP
    mid = late & (np.abs(np.mod(t, 0.05) - 0.025) < 0.01)  # 15-35 ms into each half
    delayed = AmplifierDrive(f, Q_PP, tau).charge(t[mid])
    assert np.abs(exact[mid] - delayed).max() < 1e-9 * Q_PP


def _amplifier(freq, cycles, noise, tau, mains, hum, rng, rate=10e3, delay=0.004):
    """The shunt current of a lagged square source sampled instantaneously (not the
    estimator's cell means), with mains pickup of fundamental ``hum`` and a 3rd of 30 %."""
    from pzh.drives import AmplifierDrive

    t = np.arange(int(round(cycles * rate / freq))) / rate
    d = AmplifierDrive(freq, Q_PP, delay, tau)
    h = 1e-9
    i = (d.charge(t + h) - d.charge(t - h)) / (2 * h)
    i += hum * np.cos(2 * np.pi * mains * t + rng.uniform(0, 6.3))
    i += 0.3 * hum * np.cos(6 * np.pi * mains * t + rng.uniform(0, 6.3))
    return t, i + 0.015 + rng.normal(0.0, noise, t.size)


@pytest.mark.parametrize("freq, cycles, tau, mains", [(20.0, 20, 0.15e-3, 60.0),
                                                       (30.0, 20, 0.25e-3, 50.0)])
def test_lag_and_mains_pickup_are_found_with_honest_errors(freq, cycles, tau, mains):
    """12 recordings (20 with ``PZH_FULL=1``) at 600 mA rms with 80 mA of pickup, 60 Hz on
    the 3rd harmonic of 20 Hz (an exact coincidence) or 50 Hz beside 30 Hz: the mains
    frequency is found, and the level, the charge's delay, the time constant and the
    pickup's amplitude scatter about their truths as their standard errors say (z-scores'
    rms 0.6-1.6, mean within 0.8).
    The mains frequency is found within 0.3 Hz: over 0.7-1 s of record its own error is
    0.05-0.08 Hz."""
    rng = np.random.default_rng(11)
    z = []
    for _ in range(20 if os.environ.get("PZH_FULL") == "1" else 12):
        t, i = _amplifier(freq, cycles, 0.6, tau, mains, 0.08, rng)
        d = estimate_square_drive(t, i, freq)
        assert d.mains is not None and abs(d.mains.freq - mains) < 0.3
        z.append([(d.charge_pp - Q_PP) / d.charge_pp_se,
                  (d.charge_delay - 0.004 - tau) / d.charge_delay_se,
                  (d.time_constant - tau) / d.time_constant_se,
                  (d.mains.amplitude[0] - 0.08) / d.mains.amplitude_se[0]])
        assert d.misfit < 1.6
    z = np.array(z)
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.6) & (rms < 1.6)), rms
    assert np.all(np.abs(z.mean(axis=0)) < 0.8), z.mean(axis=0)
    if freq == 20.0:
        assert 3 in d.mains.coincident


def test_no_pickup_is_reported_where_there_is_none():
    """An ideal source in white noise: no mains frequency reported in 10 recordings (the
    detection's false-alarm rate is 1e-3)."""
    rng = np.random.default_rng(2)
    for _ in range(10):
        t, i = _amplifier(10.0, 10, 0.45, 0.0, 50.0, 0.0, rng)
        assert estimate_square_drive(t, i, 10.0).mains is None


def test_mains_pickup_is_not_taken_for_the_drive(tmp_path):
    """A 4 Hz pumping test whose shunt picks up 60 Hz at 80 mA (the square wave's level is
    52 mA): the experiment's frequency check does not report the pickup as the drive, and
    the drive's estimate names the pickup."""
    from pzh.io import load_experiment
    from pzh.synth import SynthSettings, synthesize

    p = synthesize(tmp_path, "hum", pattern="offset25-BA", freq=4.0, cycles=4,
                   transition_time=0.05,
                   settings=SynthSettings(rate=5e3, current_noise=0.4, seed=4,
                                          mains_frequency=60.0, mains_amplitude=0.08))
    e = load_experiment(p["toml"])
    assert not [w for w in e.warnings if "spectrum" in w], e.warnings
    d = estimate_square_drive(e.t - e.t[0], e.raw["current"], 4.0)
    assert d.mains is not None and abs(d.mains.freq - 60.0) < 0.3
    assert abs(d.mains.amplitude[0] - 0.08) < 3 * d.mains.amplitude_se[0]
    assert 15 in d.mains.coincident
