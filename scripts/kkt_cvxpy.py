#!/usr/bin/env python3
"""An independent solve of `trainer fit`'s KKT fit (trainer/src/kkt.rs) with cvxpy, for any
learner constraints (input box, rate and output rows through the model), and the policies of the
two fits compared on held-out states.

    python3 scripts/kkt_cvxpy.py D_train.csv C.toml QPS_train.json S_test.csv QPS_test.json THETA.json

D_train.csv is `trainer expert`'s output at learner.horizon = H (s0…: the features; u0…: the
first q = m·H inputs of the expert's plan; beyond_horizon). C.toml is the learner's constraints
(`trainer expert --constraints-out`). QPS_train.json and QPS_test.json are `controller eval --theta THETA.json
--constraints C.toml --states S.csv --dump-qps` of the training features (D_train.csv's s
columns) and of the held-out ones (S_test.csv), THETA.json being `trainer fit`'s: from the
first this script takes only the constraints of each training state (box and rows M U <= W(s), which do not depend on θ),
from the second the constraints and our policy's plans.

Where the trainer projects each residual onto the free directions of the active rows, this
formulation keeps the multipliers as variables: min over θ and μ_t >= 0 of
sum_t ||θ_uu Û_t + θ_suᵀ s_t + N_t μ_t||² with θ_uu - I PSD and trace(θ_uu) <= 1e4 q, the plan
and the features divided by their RMS and the features reduced to their span, as the trainer does.
Prints the solve; the objective of both θ in this formulation (μ_t by NNLS per sample for the
trainer's θ), each divided by trace(θ_uu)² in the scaled coordinates (the fit's optimal set is a
ray); and on the held-out states the largest difference between the first m inputs of
the two policies (cvxpy's θ solved by DAQP, ours as `controller eval` solved it), relative to
the input range. KKT_CVXPY_SETTINGS (a JSON object) passes settings to Clarabel, KKT_CVXPY_VERBOSE=1 prints
its log. Needs numpy, scipy, cvxpy and daqp.
"""
import csv
import json
import os
import sys
import time
import tomllib

import cvxpy as cp
import daqp
import numpy as np
import scipy.sparse as sp

ACTIVE_TOLERANCE = 1e-9
SETTINGS = json.loads(os.environ.get("KKT_CVXPY_SETTINGS", "{}"))
VERBOSE = bool(os.environ.get("KKT_CVXPY_VERBOSE"))


def read_data(path):
    rows = list(csv.DictReader(open(path)))
    n_s = sum(1 for k in rows[0] if k[0] == "s" and k[1:].isdigit())
    q = sum(1 for k in rows[0] if k[0] == "u" and k[1:].isdigit())
    s = np.array([[float(r[f"s{i}"]) for i in range(n_s)] for r in rows])
    u = np.array([[float(r[f"u{i}"]) for i in range(q)] for r in rows])
    beyond = np.array([r.get("beyond_horizon", "0") == "1" for r in rows])
    expert = np.array([r.get("expert", "1") != "0" for r in rows])
    return s, u, beyond, expert


def read_qps(path):
    d = json.load(open(path))
    q = d["q"]
    a = np.array(d["a"], dtype=float).reshape(-1, q)
    lo, hi = np.array(d["lo"], dtype=float), np.array(d["hi"], dtype=float)
    b = np.array(d["b"], dtype=float).reshape(len(d["b"]), -1)
    return q, a, lo, hi, b, np.array(d["u"], dtype=float)


def active_normals(u, a, lo, hi, b):
    """The outward normals of the rows active at plan u: box entries at a bound, rows at W."""
    normals = []
    for i in range(len(u)):
        if u[i] >= hi[i] - ACTIVE_TOLERANCE * (1 + abs(hi[i])):
            normals.append(np.eye(len(u))[i])
        elif u[i] <= lo[i] + ACTIVE_TOLERANCE * (1 + abs(lo[i])):
            normals.append(-np.eye(len(u))[i])
    for row, w in zip(a, b):
        if w - row @ u <= ACTIVE_TOLERANCE * (1 + abs(w)):
            normals.append(row)
    return np.array(normals).reshape(-1, len(u))


def plan(uu, su, s, a, lo, hi, w):
    q = len(lo)
    bupper = np.concatenate([hi, w])
    blower = np.concatenate([lo, np.full(len(w), -1e30)])
    x, _, flag, _ = daqp.solve(2 * uu, 2 * su.T @ s, a, bupper, blower, np.zeros(q + len(w), dtype=np.int32))
    if flag != 1:
        raise SystemExit(f"DAQP exit flag {flag}")
    return np.array(x)


def objective(uu, su, us, ss, normals):
    """Sum over samples of min over μ >= 0 of ||θ_uu Û + θ_suᵀ s + N μ||², over trace(θ_uu)²."""
    from scipy.optimize import nnls
    total = 0.0
    for ut, st, n in zip(us, ss, normals):
        g = uu @ ut + su.T @ st
        if len(n):
            _, r = nnls(n.T, -g)
            total += r * r
        else:
            total += g @ g
    return total / np.trace(uu) ** 2


def main(train, constraints, qps_train, states_test, qps_test, theta_path):
    m = len(tomllib.load(open(constraints, "rb"))["u_min"])
    s, u, beyond, expert = read_data(train)
    q, a, lo, hi, b, _ = read_qps(qps_train)
    if len(b) != len(s) or u.shape[1] != q:
        sys.exit(f"{qps_train}: {len(b)} states of q = {q}; {train}: {len(s)} rows of q = {u.shape[1]}")
    keep = expert & ~beyond
    if not keep.any():
        keep = expert
    s, u, b = s[keep], u[keep], b[keep]
    # The features' span, and the RMS scaling of the plan and the reduced features.
    w, v = np.linalg.eigh(s.T @ s)
    basis = v[:, w > 1e-12 * w.max()]
    st = s @ basis
    sigma_u, sigma_s = np.sqrt((u ** 2).mean()), np.sqrt((st ** 2).mean())
    us, ss = u / sigma_u, st / sigma_s
    uu, su = cp.Variable((q, q), symmetric=True), cp.Variable((basis.shape[1], q))
    # Stationarity of every sample, stacked: G = θ_uu Ûᵀ + θ_suᵀ Sᵀ (q × T), plus N_t μ_t per column.
    g = uu @ us.T + su.T @ ss.T
    normals = [active_normals(ut, a, lo, hi, bt) for ut, bt in zip(u, b)]
    count = sum(len(n) for n in normals)
    mu = cp.Variable(count, nonneg=True) if count else None
    if count:
        # A sparse map from μ to the q × T residual's columns (column-major vec).
        rows, cols, vals, at = [], [], [], 0
        for t, n in enumerate(normals):
            for normal in n:
                for i in np.nonzero(normal)[0]:
                    rows.append(t * q + i)
                    cols.append(at)
                    vals.append(normal[i])
                at += 1
        spread = sp.csr_matrix((vals, (rows, cols)), shape=(q * len(u), count))
        residual = cp.vec(g, order="F") + spread @ mu
    else:
        residual = cp.vec(g, order="F")
    constraints = [uu - np.eye(q) >> 0, cp.trace(uu) <= 1e4 * q]
    problem = cp.Problem(cp.Minimize(cp.sum_squares(residual)), constraints)
    start = time.time()
    problem.solve(solver="CLARABEL", verbose=VERBOSE, **SETTINGS)
    elapsed = time.time() - start
    uu_v, su_v = uu.value / sigma_u ** 2, basis @ su.value / (sigma_u * sigma_s)
    theta = json.load(open(theta_path))
    uu_t, su_t = np.array(theta["theta_uu"]), np.array(theta["theta_su"])
    # Both θ in the scaled, reduced coordinates of the formulation above.
    scaled = [(uu_x * sigma_u ** 2, basis.T @ su_x * sigma_u * sigma_s) for uu_x, su_x in ((uu_v, su_v), (uu_t, su_t))]
    objectives = [objective(a_, b_, us, ss, normals) for a_, b_ in scaled]
    # The held-out states: both policies' first m inputs.
    q_t, a_t, lo_t, hi_t, b_t, ours = read_qps(qps_test)
    s_test = np.array([[float(v) for v in r] for r in list(csv.reader(open(states_test)))[1:]])
    if len(s_test) != len(b_t) or q_t != q:
        sys.exit(f"{qps_test}: {len(b_t)} states of q = {q_t}; {states_test}: {len(s_test)} states, q = {q}")
    input_range = float(np.max(hi_t[:m] - lo_t[:m]))
    diff = max(
        float(np.max(np.abs(plan(uu_v, su_v, x, a_t, lo_t, hi_t, w_t)[:m] - u_ours[:m])))
        for x, w_t, u_ours in zip(s_test, b_t, ours)
    )
    print(json.dumps({
        "cvxpy_status": problem.status,
        "objective": problem.value,
        "solve_s": round(elapsed, 2),
        "samples": int(len(u)),
        "multipliers": count,
        "objective_over_trace_squared_cvxpy": objectives[0],
        "objective_over_trace_squared_trainer": objectives[1],
        "q": q,
        "held_out_states": len(s_test),
        "largest_first_input_difference_relative_to_range": diff / input_range,
    }))


if __name__ == "__main__":
    if len(sys.argv) != 7:
        sys.exit(__doc__)
    main(*sys.argv[1:])
