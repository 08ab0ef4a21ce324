#!/usr/bin/env python3
"""The expert MPC side by side with DAQP (pip install daqp numpy): the condensed QP sequences that
`cargo bench -p trainer --bench expert_mpc` dumps (the paper's closed loop, 10 000 samples, N = 75)
solved by DAQP warm-started (one daqp.Model, f and the bounds updated per sample, as in a control
loop), timed by DAQP's own C timer (info['solve_time']), against the active-set expert's solve
time measured in the same bench run. Also the largest difference between DAQP's plan and ours:
both are exact active-set solvers, so they must agree to rounding.

    python3 scripts/expert_compare.py            # runs the bench with MIMIC_MPC_DUMP, then DAQP
    python3 scripts/expert_compare.py DIR        # only DAQP, on a dump already in DIR
"""
import glob
import json
import os
import subprocess
import sys
import tempfile

import daqp
import numpy as np


def pct(v, q):
    v = sorted(v)
    return v[round((len(v) - 1) * q)]


def compare(path):
    case = json.load(open(path))
    nu = case["inputs"]
    H = np.array(case["hessian"], dtype=float).reshape(nu, nu)
    lo, hi = np.array(case["lo"], dtype=float), np.array(case["hi"], dtype=float)
    rows = np.array(case["rows"], dtype=float).reshape(-1, nu)
    n_general = rows.shape[0]
    blower_general = np.full(n_general, -1e30)
    times, worst_u0, worst_plan = [], 0.0, 0.0
    model = None
    for f, b, plan in zip(case["f"], case["b"], case["plan"]):
        f = np.array(f, dtype=float)
        bupper = np.concatenate([hi, np.array(b, dtype=float)])
        blower = np.concatenate([lo, blower_general])
        if model is None:
            model = daqp.Model()
            model.setup(H, f, rows, bupper, blower, np.zeros(len(bupper), dtype=np.int32))
        else:
            model.update(f=f, bupper=bupper, blower=blower)
        x, _, flag, info = model.solve()
        if flag != 1:
            raise SystemExit(f"{path}: DAQP exit flag {flag}")
        times.append(info["solve_time"] * 1e6)
        diff = np.abs(np.array(x) - np.array(plan))
        worst_u0 = max(worst_u0, float(diff[0]))
        worst_plan = max(worst_plan, float(np.max(diff)))
    ours = [t / 1e3 for t in case["solve_ns"]]
    print(f"{case['name']:<10} {nu:>3} {nu * 2 + n_general:>4} | {pct(ours, .5):7.2f} {pct(ours, .99):7.2f} | "
          f"{pct(times, .5):7.2f} {pct(times, .99):7.2f} | {pct(ours, .5) / pct(times, .5):5.2f} | "
          f"{worst_u0:.1e} {worst_plan:.1e}")


def main(directory):
    print(f"{'problem':<10} {'n':>3} {'rows':>4} | {'ours p50':>7} {'p99':>7} | {'DAQP p50':>7} {'p99':>7} | "
          f"ratio | max |u0 - u0_daqp|, |U - U_daqp| (V)")
    for path in sorted(glob.glob(f"{directory}/mpc_*.json")):
        compare(path)
    print("(µs per sample: ours = the active-set solve in the bench run; DAQP = its own C timer, warm-started;"
          " ratio = ours/DAQP at p50)")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(sys.argv[1])
    else:
        directory = tempfile.mkdtemp(prefix="mimic-mpc-")
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        subprocess.run(["cargo", "bench", "-p", "trainer", "--bench", "expert_mpc"], cwd=root, check=True,
                       env={**os.environ, "MIMIC_MPC_DUMP": directory})
        main(directory)
