#!/usr/bin/env python3
"""An independent solve of `trainer fit`'s horizon problem (trainer/src/kkt.rs) with cvxpy.

    python3 scripts/horizon_cvxpy.py D_train.csv H D_test.csv [THETA.json]

D_train.csv is `trainer expert`'s output with learner.horizon = H (u0..u{H-1}: the plan's first
H inputs; beyond_horizon: the plan is active after them), for one input bounded by |u| <= 24 (the
helicopter). The trainer's problem: the KKT residual of the H-step QP at the expert's plans,
complementarity from the plan's active entries, multipliers >= 0, theta_uu >= I, plan and
features divided by their RMS; the scale fixed by trace(theta_uu) <= 1e4 H here (cvxpy's
Clarabel fails with the trainer's equality, which our direct call needs). Prints the policy's error
against the expert's first input on D_test.csv's states (u0 there is the expert's), and with
THETA.json the largest difference between the two policies. Needs numpy, cvxpy and daqp.
"""
import csv
import json
import sys
import time

import cvxpy as cp
import daqp
import numpy as np

U_MAX = 24.0


def read(path, h):
    rows = list(csv.DictReader(open(path)))
    n_s = sum(1 for k in rows[0] if k.startswith("s"))
    s = np.array([[float(r[f"s{i}"]) for i in range(n_s)] for r in rows])
    u = np.array([[float(r[f"u{k}"]) for k in range(h)] for r in rows])
    beyond = np.array([r.get("beyond_horizon", "0") == "1" for r in rows])
    return s, u, beyond


def policy(uu, su, s, h):
    x, *_ = daqp.solve(2 * uu, 2 * su.T @ s, np.zeros((0, h)), np.full(h, U_MAX), np.full(h, -U_MAX),
                       np.zeros(h, dtype=np.int32))
    return x[0]


def main(train, h, test, theta_path=None):
    s, u, beyond = read(train, h)
    s, u = s[~beyond], u[~beyond]
    w, v = np.linalg.eigh(s.T @ s)
    basis = v[:, w > 1e-12 * w.max()]
    st = s @ basis
    sigma_u, sigma_s = np.sqrt((u ** 2).mean()), np.sqrt((st ** 2).mean())
    us, ss = u / sigma_u, st / sigma_s
    tol = 1e-9 * (1 + U_MAX)
    upper, lower = u >= U_MAX - tol, u <= -U_MAX + tol
    free = ~(upper | lower)
    uu, su = cp.Variable((h, h), symmetric=True), cp.Variable((basis.shape[1], h))
    g = uu @ us.T + su.T @ ss.T
    constraints = [uu - np.eye(h) >> 0, cp.trace(uu) <= 1e4 * h]
    if upper.any():
        constraints.append(cp.multiply(g, upper.T.astype(float)) <= 0)
    if lower.any():
        constraints.append(cp.multiply(g, lower.T.astype(float)) >= 0)
    problem = cp.Problem(cp.Minimize(cp.sum_squares(cp.multiply(g, free.T.astype(float)))), constraints)
    start = time.time()
    problem.solve(solver="CLARABEL")
    print(f"cvxpy: {problem.status}, objective {problem.value:.3e}, {time.time() - start:.2f} s, {len(u)} samples")
    uu_v, su_v = uu.value / sigma_u ** 2, basis @ su.value / (sigma_u * sigma_s)
    s_test, u_test, _ = read(test, 1)
    errors = np.sort([abs(policy(uu_v, su_v, x, h) - e[0]) for x, e in zip(s_test, u_test)])
    print(f"held-out |u - u_expert| (V): max {errors[-1]:.2e}, p99 {errors[int(0.99 * len(errors))]:.2e}")
    if theta_path:
        theta = json.load(open(theta_path))
        uu_t, su_t = np.array(theta["theta_uu"]), np.array(theta["theta_su"])
        diff = max(abs(policy(uu_v, su_v, x, h) - policy(uu_t, su_t, x, h)) for x in s_test)
        print(f"largest difference from {theta_path}'s policy: {diff:.2e} V")


if __name__ == "__main__":
    if len(sys.argv) not in (4, 5):
        sys.exit(__doc__)
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3], *sys.argv[4:])
