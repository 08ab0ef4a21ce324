#!/usr/bin/env python3
"""The LMI (17) of the paper written in cvxpy and solved by Clarabel, as a reference for
`trainer fit` (pip install cvxpy clarabel numpy).

    python3 scripts/cvxpy_lmi.py --data D.csv --constraints C.toml [--form psd|soc]
        [--trace-bound TAU] [--theta-out THETA.json]
        [--compare THETA.json --eval-data D_test.csv]

D.csv and C.toml are the files of `trainer fit`: header s0,…,u0,…,value[,expert] (rows with
expert = 0 are skipped, as trainer does); C.toml with u_min/u_max, M/W and an optional [state]
table, compiled as learner::LearnerConstraints does: rows u ≤ u_max, −u ≤ −u_min, M u ≤ W, and
for [state] H(A x + B u) ≤ h with x the first n features, i.e. rows H B and right-hand sides
h − H A x (H = the unit rows of x_max, then minus the unit rows of x_min, then the rows of H).

The problem, as the paper states it (no change of variables, θ_su on all n_s features):

    min  Σ_t ûᵀθ_uu û + 2 ŝᵀθ_su û + γ_t/4 + W(ŝ_t)ᵀλ_t
    s.t. θ_uu ⪰ I,  λ_t ≥ 0,  [[θ_uu, g_t], [g_tᵀ, γ_t]] ⪰ 0,  g_t = M(ŝ_t)ᵀλ_t + 2θ_suᵀŝ_t

--form psd: one (m+1)×(m+1) PSD block per sample through cp.bmat (any m). --form soc (m = 1):
the same block as the rotated cone θ_uu γ_t ≥ g_t², written ‖(2g_t, θ_uu − γ_t)‖ ≤ θ_uu + γ_t,
vectorized over t. --trace-bound adds trace(θ_uu) ≤ TAU (trainer's conic forms use 1e4; off by
default, as in the paper).

Prints one JSON line: wall time of problem.solve() (cvxpy compile + solve), Clarabel's own solve
time, status, objective, θ and, with --compare, the largest |h_θ(s) − h_θ'(s)| over the features
of --eval-data (m = 1: h_θ(s) = clamp(−ŝᵀθ_su/θ_uu, lo(s), hi(s)) over the rows above).
"""
import argparse
import json
import sys
import time
import tomllib

import cvxpy as cp
import numpy as np


def fail(msg):
    print(f"cvxpy_lmi: {msg}", file=sys.stderr)
    sys.exit(2)


def read_data(path):
    with open(path) as f:
        header = f.readline().strip().split(",")
    s_cols = [i for i, h in enumerate(header) if h.startswith("s") and h[1:].isdigit()]
    u_cols = [i for i, h in enumerate(header) if h.startswith("u") and h[1:].isdigit()]
    if not s_cols or not u_cols:
        fail(f"{path}: the header must be s0,…,u0,…[,value][,expert]; found {','.join(header)}")
    raw = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if not np.all(np.isfinite(raw[:, s_cols + u_cols])):
        fail(f"{path}: non-finite features or inputs")
    if "expert" in header:
        raw = raw[raw[:, header.index("expert")] != 0]
    return raw[:, s_cols], raw[:, u_cols]


def read_constraints(path, m, n_s):
    """Rows M (d×m), W0 (d) and W_s (d×n_s): W(s) = W0 + W_s s."""
    with open(path, "rb") as f:
        spec = tomllib.load(f)
    known = {"u_min", "u_max", "M", "W", "state"}
    if set(spec) - known:
        fail(f"{path}: unknown fields {sorted(set(spec) - known)}")
    rows, w0, ws = [], [], []

    def push(row, w, w_s=None):
        rows.append(np.asarray(row, dtype=float))
        w0.append(float(w))
        ws.append(np.zeros(n_s) if w_s is None else w_s)

    u_lo = spec.get("u_min", [-np.inf] * m)
    u_hi = spec.get("u_max", [np.inf] * m)
    if len(u_lo) != m or len(u_hi) != m:
        fail(f"{path}: u_min/u_max must have {m} numbers")
    for i in range(m):
        e = np.eye(m)[i]
        if np.isfinite(u_hi[i]):
            push(e, u_hi[i])
        if np.isfinite(u_lo[i]):
            push(-e, -u_lo[i])
    for row, w in zip(spec.get("M", []), spec.get("W", [])):
        if len(row) != m:
            fail(f"{path}: each row of M must have {m} numbers")
        push(row, w)
    if "state" in spec:
        st = spec["state"]
        a, b = np.asarray(st["A"], dtype=float), np.asarray(st["B"], dtype=float).reshape(-1, m)
        n = a.shape[0]
        if n > n_s:
            fail(f"{path}: state.A has {n} states but the features have {n_s}")
        h_list = []
        for i, v in enumerate(st.get("x_max", [])):
            h_list.append((np.eye(n)[i], v))
        for i, v in enumerate(st.get("x_min", [])):
            h_list.append((-np.eye(n)[i], -v))
        for row, v in zip(st.get("H", []), st.get("h", [])):
            h_list.append((np.asarray(row, dtype=float), v))
        for h_row, h_rhs in h_list:
            w_s = np.zeros(n_s)
            w_s[:n] = -(h_row @ a)
            push(h_row @ b, h_rhs, w_s)
    if not rows:
        return np.zeros((0, m)), np.zeros(0), np.zeros((0, n_s))
    return np.array(rows), np.array(w0), np.array(ws)


def build(S, U, M, W, form, trace_bound):
    T, n_s = S.shape
    m, d = U.shape[1], M.shape[0]
    th_su = cp.Variable((n_s, m), name="theta_su")
    th_uu = cp.Variable((m, m), symmetric=True, name="theta_uu")
    gam = cp.Variable(T, name="gamma")
    lam = cp.Variable((T, d), nonneg=True, name="lambda") if d > 0 else None
    # Σ ûᵀθ_uu û + 2 ŝᵀθ_su û: linear in θ.
    obj = cp.sum(cp.multiply(U.T @ U, th_uu)) + 2 * cp.sum(cp.multiply(S.T @ U, th_su)) + cp.sum(gam) / 4
    if d > 0:
        obj = obj + cp.sum(cp.multiply(W, lam))
    cons = [th_uu >> np.eye(m)]
    if trace_bound is not None:
        cons.append(cp.trace(th_uu) <= trace_bound)
    G = 2 * S @ th_su + (lam @ M if d > 0 else 0)  # T×m, row t is g_tᵀ
    if form == "soc":
        if m != 1:
            fail("--form soc needs m = 1")
        g = G[:, 0]
        cons.append(cp.SOC(th_uu[0, 0] + gam, cp.vstack([2 * g, th_uu[0, 0] - gam]), axis=0))
    else:
        for t in range(T):
            gt = cp.reshape(G[t, :], (m, 1), order="C")
            cons.append(cp.bmat([[th_uu, gt], [gt.T, cp.reshape(gam[t], (1, 1), order="C")]]) >> 0)
    return cp.Problem(cp.Minimize(obj), cons), th_su, th_uu


def policy(theta_su, theta_uu, S, M, W):
    """h_θ for m = 1: the unconstrained minimizer clamped to the interval the rows allow."""
    u = -(S @ theta_su[:, 0]) / theta_uu[0, 0]
    lo, hi = np.full(len(S), -np.inf), np.full(len(S), np.inf)
    for j in range(M.shape[0]):
        mj = M[j, 0]
        if mj > 0:
            hi = np.minimum(hi, W[:, j] / mj)
        elif mj < 0:
            lo = np.maximum(lo, W[:, j] / mj)
    return np.clip(u, lo, hi)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--constraints", required=True)
    ap.add_argument("--form", choices=["psd", "soc"], default="psd")
    ap.add_argument("--trace-bound", type=float, default=None)
    ap.add_argument("--theta-out")
    ap.add_argument("--compare", help="a THETA.json (e.g. trainer fit's) to compare policies with")
    ap.add_argument("--eval-data", help="D.csv whose features are the held-out states")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()

    S, U = read_data(args.data)
    T, n_s = S.shape
    m = U.shape[1]
    M, W0, Ws = read_constraints(args.constraints, m, n_s)
    W = W0[None, :] + S @ Ws.T  # T×d
    prob, th_su, th_uu = build(S, U, M, W, args.form, args.trace_bound)
    start = time.perf_counter()
    prob.solve(solver=cp.CLARABEL, verbose=args.verbose)
    wall = time.perf_counter() - start
    out = {
        "form": args.form,
        "samples": T,
        "status": prob.status,
        "objective": prob.value,
        "wall_time": wall,
        "solver_time": prob.solver_stats.solve_time,
        "iterations": prob.solver_stats.num_iters,
        "compile_time": prob.compilation_time,
    }
    ok = th_su.value is not None
    if ok:
        out["theta_su"] = th_su.value.tolist()
        out["theta_uu"] = th_uu.value.tolist()
        if args.theta_out:
            with open(args.theta_out, "w") as f:
                json.dump({"theta_su": out["theta_su"], "theta_uu": out["theta_uu"]}, f)
    if args.compare and ok:
        if m != 1:
            out["policy_max_diff"] = None
            out["policy_note"] = "policy comparison implemented for m = 1 only"
        else:
            other = json.load(open(args.compare))
            S_eval = read_data(args.eval_data)[0] if args.eval_data else S
            W_eval = W0[None, :] + S_eval @ Ws.T
            ua = policy(th_su.value, th_uu.value, S_eval, M, W_eval)
            ub = policy(np.array(other["theta_su"]), np.array(other["theta_uu"]), S_eval, M, W_eval)
            out["policy_max_diff"] = float(np.max(np.abs(ua - ub)))
            out["policy_states"] = len(S_eval)
    print(json.dumps(out))
    return 0 if prob.status == cp.OPTIMAL else 1


if __name__ == "__main__":
    sys.exit(main())
