#!/usr/bin/env python3
"""Times DAQP (pip install daqp numpy) on the QP sequences the mimic bench dumped, with DAQP's
own C timer (info['solve_time']), cold (daqp.solve per QP) and warm (one daqp.Model, update of
f and b between solves, as in a control loop). Also checks that DAQP's minimizers agree with
mimic's.

    MIMIC_QP_DUMP=/tmp/qps cargo bench -p learner --bench qp_latency
    python3 scripts/daqp_compare.py /tmp/qps
"""
import glob
import json
import sys

import daqp
import numpy as np


def pct(v, q):
    v = sorted(v)
    return v[round((len(v) - 1) * q)]


def main(directory):
    print(f"{'m':>2} {'d':>3} {'start':>5} | {'p50':>6} {'p99':>6} {'p99.9':>7} {'max':>7} | max |u_daqp - u_mimic|")
    for path in sorted(glob.glob(f"{directory}/qp_m*_d*.json"), key=lambda p: (len(p), p)):
        case = json.load(open(path))
        m, d = case["m"], case["d"]
        H = np.array(case["H"], dtype=float)
        A = np.array(case["A"], dtype=float).reshape(-1, m)
        lo, hi = np.array(case["u_lo"]), np.array(case["u_hi"])
        fs, bs, us = case["f"], case["b"], case["u"]
        blower_rows = np.full(A.shape[0], -1e30)
        for warm in (True, False):
            times, worst = [], 0.0
            model = None
            for f, b, u in zip(fs, bs, us):
                f = np.array(f, dtype=float)
                bupper = np.concatenate([hi, np.array(b, dtype=float)])
                blower = np.concatenate([lo, blower_rows])
                if warm:
                    if model is None:
                        model = daqp.Model()
                        model.setup(H, f, A, bupper, blower, np.zeros(len(bupper), dtype=np.int32))
                    else:
                        model.update(f=f, bupper=bupper, blower=blower)
                    x, _, flag, info = model.solve()
                else:
                    x, _, flag, info = daqp.solve(H, f, A, bupper, blower, np.zeros(len(bupper), dtype=np.int32))
                if flag != 1:
                    raise SystemExit(f"{path}: DAQP exit flag {flag}")
                times.append(info["solve_time"] * 1e9)
                worst = max(worst, float(np.max(np.abs(np.array(x) - np.array(u)))))
            print(f"{m:>2} {d:>3} {'warm' if warm else 'cold':>5} | {pct(times, .5):6.0f} {pct(times, .99):6.0f} "
                  f"{pct(times, .999):7.0f} {max(times):7.0f} | {worst:.1e}")
    print("(ns, DAQP's own solve_time: excludes setup and Python, includes nothing of forming f = 2 θ_suᵀ s)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/tmp/qps")
