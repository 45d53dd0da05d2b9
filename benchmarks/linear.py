"""Linear analysis speed: linearise the default rig and evaluate 200 frequencies.

Usage: python benchmarks/linear.py [--quick]

pzh: exact CasADi Jacobians at rest, then one sparse LU per frequency. Baseline: the same
(A, B, C, D) as dense arrays through scipy.signal.freqresp. Both on the default rig and on
8x its lumps; the responses are checked to agree. scipy.signal converts the state space to
zeros/poles/gain through the characteristic polynomial, which overflows for tens of lightly
damped states; that failure is reported, and a dense ``numpy.linalg.solve`` per frequency is
timed as the baseline that works.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from _timing import best_of
from scipy import signal

from pzh.linear import linear_model
from pzh.model import ModelOptions
from pzh.rig import load_rig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeat = 1 if args.quick else 5
    rig = load_rig()
    f = np.logspace(0, 3, 200)
    print(f"{'lumps x':>8s} {'states':>7s} {'linearise s':>12s} {'200 freqs s':>12s} "
          f"{'scipy.signal':>14s} {'dense solve s':>14s} {'ratio':>7s} {'max rel diff':>13s}")
    for k in (1, 8):
        opts = ModelOptions(lump_factor=k)
        t_lin, lm = best_of(lambda opts=opts: linear_model(rig, "B-open", options=opts), repeat)
        t_fr, H = best_of(lambda lm=lm: lm.freqresp(f), repeat)
        A = lm.A.toarray()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sysd = signal.StateSpace(A, lm.B, lm.C[:1], lm.D[:1])
                t_sp, _ = best_of(lambda sysd=sysd: signal.freqresp(sysd, w=2 * np.pi * f), 1)
            sp_txt = f"{t_sp:14.4f}"
        except (np.linalg.LinAlgError, ValueError):
            sp_txt = f"{'fails':>14s}"

        def dense(A=A, lm=lm):
            n = A.shape[0]
            return np.array([lm.C[0] @ np.linalg.solve(2j * np.pi * fi * np.eye(n) - A,
                                                       lm.B[:, 0]) for fi in f])

        t_d, Hd = best_of(dense, repeat)
        diff = np.abs(H - Hd).max() / np.abs(Hd).max()
        print(f"{k:8d} {lm.n:7d} {t_lin:12.3f} {t_fr:12.4f} {sp_txt} {t_d:14.4f} "
              f"{t_d / t_fr:7.1f} {diff:13.2e}")


if __name__ == "__main__":
    main()
