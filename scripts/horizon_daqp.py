#!/usr/bin/env python3
"""Times DAQP (pip install daqp numpy) warm-started on the learner's H-step QPs that
`controller eval --dump-qps` wrote, with DAQP's own C timer (info['solve_time']): one daqp.Model,
f and b updated between solves as in a control loop, the states in file order. Checks that
DAQP's plans agree with ours. Prints one JSON line per file.

    controller eval ... --bench 20 --dump-qps qps.json
    python3 scripts/horizon_daqp.py qps.json [...]

With --text=OUT it only writes the one file given in the plain form scripts/daqp_bench.c reads
(DAQP's C code timed from C): "q g states", then H, the general rows, lo, hi, and per state f,
b and our plan, all numbers in shortest round-trip form.
"""
import json
import sys

import daqp
import numpy as np


def pct(v, q):
    v = sorted(v)
    return v[round((len(v) - 1) * q)]


def time_file(path, passes):
    d = json.load(open(path))
    q = d["q"]
    P = np.array(d["p"], dtype=float)
    A = np.array(d["a"], dtype=float).reshape(-1, q)
    lo, hi = np.array(d["lo"], dtype=float), np.array(d["hi"], dtype=float)
    # DAQP: the first q constraints are simple bounds on U, the rest the rows of A.
    blower_rows = np.full(A.shape[0], -1e30)
    sense = np.zeros(q + A.shape[0], dtype=np.int32)
    model, times, worst = None, [], 0.0
    for rep in range(passes):
        for f, b, u in zip(d["f"], d["b"], d["u"]):
            f = np.array(f, dtype=float)
            bupper = np.concatenate([hi, np.array(b, dtype=float)])
            blower = np.concatenate([lo, blower_rows])
            if model is None:
                model = daqp.Model()
                model.setup(P, f, A, bupper, blower, sense)
            else:
                model.update(f=f, bupper=bupper, blower=blower)
            x, _, flag, info = model.solve()
            if flag != 1:
                raise SystemExit(f"{path}: DAQP exit flag {flag}")
            times.append(info["solve_time"] * 1e9)
            if rep == 0:
                worst = max(worst, float(np.max(np.abs(np.array(x) - np.array(u)))))
    return {
        "file": path,
        "q": q,
        "general_rows": int(A.shape[0]),
        "states": len(d["f"]),
        "passes": passes,
        "daqp_warm_p50_ns": pct(times, 0.5),
        "daqp_warm_p99_ns": pct(times, 0.99),
        "daqp_warm_max_ns": max(times),
        "max_plan_difference": worst,
    }


def write_text(path, out):
    d = json.load(open(path))
    numbers = lambda v: " ".join(repr(float(x)) for x in v)
    lines = [f"{d['q']} {len(d['a'])} {len(d['f'])}"]
    lines += [numbers(v) for v in ([x for row in d["p"] for x in row], [x for row in d["a"] for x in row], d["lo"], d["hi"])]
    lines += [numbers(f + b + u) for f, b, u in zip(d["f"], d["b"], d["u"])]
    with open(out, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    files = [a for a in sys.argv[1:] if not a.startswith("--")]
    unknown = [a for a in sys.argv[1:] if a.startswith("--") and not a.startswith(("--passes=", "--text="))]
    if unknown:
        raise SystemExit(f"unknown option {unknown[0]!r}: the options are --passes=N and --text=OUT")
    passes = next((int(a.split("=")[1]) for a in sys.argv[1:] if a.startswith("--passes=")), 20)
    text = next((a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--text=")), None)
    if text is not None:
        if len(files) != 1:
            raise SystemExit("--text=OUT takes exactly one dump file")
        write_text(files[0], text)
    else:
        for path in files:
            print(json.dumps(time_file(path, passes)))
