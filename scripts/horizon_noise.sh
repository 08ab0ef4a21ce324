#!/usr/bin/env bash
# The horizon fit on noisy labels: Gaussian noise on every entry of the expert's plan in
# D_train.csv of a scripts/horizon_daqp.sh run (seeded, clipped to the ±24 V box), `trainer fit`,
# and the held-out error against the noiseless expert. H = 1 is the LMI (17), H > 1 the KKT fit.
#
#   scripts/horizon_noise.sh WORK      (WORK: the directory horizon_daqp.sh printed)
set -euo pipefail
cd "$(dirname "$0")/.."
W="${1:?the WORK directory of scripts/horizon_daqp.sh}"; N="$W/noise"; BIN="${BIN:-target/release}"; mkdir -p "$N"
for H in 1 10 20; do for sigma in 0 0.01 0.1 0.5; do
python3 - $W/D_train_h$H.csv $N/D_h${H}_s$sigma.csv $sigma <<'PY'
import csv, sys, random
src, dst, sigma = sys.argv[1], sys.argv[2], float(sys.argv[3])
random.seed(7)
rows = list(csv.reader(open(src)))
head = rows[0]
ucols = [i for i, h in enumerate(head) if h.startswith("u")]
bcol = head.index("beyond_horizon") if "beyond_horizon" in head else None
with open(dst, "w") as f:
    w = csv.writer(f)
    w.writerow(head)
    for r in rows[1:]:
        for i in ucols:
            r[i] = repr(max(-24.0, min(24.0, float(r[i]) + random.gauss(0, sigma))))
        w.writerow(r)
PY
rm -f "$N/T_h${H}_s$sigma.json" "$N/U_h${H}_s$sigma.csv"
fit=$("$BIN/trainer" fit --data "$N/D_h${H}_s$sigma.csv" --constraints "$W/C_h$H.toml" --out "$N/T_h${H}_s$sigma.json" 2>&1 | tail -1 || true)
"$BIN/controller" eval --theta "$N/T_h${H}_s$sigma.json" --constraints "$W/C_h$H.toml" --states "$W/S_test_h$H.csv" \
  --out "$N/U_h${H}_s$sigma.csv" > /dev/null 2>&1 || true
python3 - $W/D_test_h$H.csv $N/U_h${H}_s$sigma.csv $H $sigma "$fit" <<'PY'
import csv, sys, json, math
e = [float(r["u0"]) for r in csv.DictReader(open(sys.argv[1]))]
try:
    l = [float(r["u0"]) for r in csv.DictReader(open(sys.argv[2]))]
except FileNotFoundError:
    print(sys.argv[3], sys.argv[4], "no theta", sys.argv[5]); sys.exit()
err = sorted(abs(a - b) for a, b in zip(e, l))
rms = math.sqrt(sum(x * x for x in err) / len(err))
fit = json.loads(sys.argv[5])
print(f"H={sys.argv[3]:>2} sigma={sys.argv[4]:>4}: rms {rms:.3e} p99 {err[round(.99*(len(err)-1))]:.3e} max {err[-1]:.3e} | fit {fit['status']} {fit['solve_time']:.2f}s samples {fit['samples']}")
PY
done; done
