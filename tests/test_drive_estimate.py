"""The drive estimated from a noisy shunt current (thesis sec. 5.4.1, fig. 5.3-5.5)."""

import numpy as np
import pytest

from pzh.conditioning import charge_from_current, estimate_square_drive, triangle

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
    """40 recordings with 400 mA rms at 10 kHz: the stated standard errors of the level and
    the delay are within 0.6-1.6 of the estimates' real spread, the level is unbiased, and
    the level's error is sigma / (I0 sqrt N) (7 % at 3 Hz over 6 cycles, 1 % at 50 Hz over
    20)."""
    rng = np.random.default_rng(7)
    amp, amp_se, dly, dly_se = [], [], [], []
    for _ in range(40):
        t, i, _ = _shunt(freq, cycles, 0.4, rng)
        d = estimate_square_drive(t, i, freq)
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
    assert abs(np.mean(amp) / Q_PP - 1) < 3 * theory / np.sqrt(40)
    assert 0.6 < np.std(dly) / np.mean(dly_se) < 1.6
    assert abs(np.mean(dly) - 0.0123) < 3 * np.std(dly) / np.sqrt(40)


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


def test_misfit_says_when_the_amplifier_is_not_a_square_current_source():
    """A current amplifier with a 2 ms first-order lag (its step response) or a sine drive:
    the cycle-averaged residual stands far above the noise; an ideal one does not."""
    rng = np.random.default_rng(5)
    freq, rate = 10.0, 10e3
    t, i, _ = _shunt(freq, 10, 0.1, rng, rate=rate)
    assert estimate_square_drive(t, i, freq).misfit < 1.5
    from scipy.signal import lfilter

    a = np.exp(-1 / (rate * 2e-3))
    lagged = lfilter([1 - a], [1, -a], i - 0.015) + 0.015
    assert estimate_square_drive(t, lagged, freq).misfit > 3
    sine = 2 * np.pi * freq * Q_PP / 2 * np.sin(2 * np.pi * freq * t) \
        + rng.normal(0, 0.1, t.size)
    assert estimate_square_drive(t, sine, freq).misfit > 3
