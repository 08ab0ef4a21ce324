#!/usr/bin/env bash
# The learner horizon H on a state-bounded expert, offline, and the learner's H-step QP against
# DAQP warm-started on the same QPs, side by side in one run (issue 20).
#
#   scripts/horizon_daqp.sh [H ...]          (default: 1 10 20 30)
#
# Needs: pip install daqp numpy; the release binaries (cargo build --release --workspace --bins).
# The expert: the helicopter's MPC with R = 1e-3 and the pitch rate bounded by ±0.5 rad/s (the
# bound binds along the closed loop), driving the plant for 60 s (`mimic run`, setting (1a)).
# For each H: the first 40 s of states labelled by `trainer expert` with learner.horizon = H,
# `trainer fit`, then `controller eval` on the last 20 s: the held-out input error, our solve
# time (--bench, 20 warm passes) and, right after, DAQP's on the QPs it dumped, 20 warm passes
# each way, alternated for ROUNDS rounds (default 5), with the largest difference of the plans:
#   - daqp: the wheel, DAQP's own timer, which covers its iteration only;
#   - daqp_c: DAQP's C code built here (scripts/daqp_c_build.sh), per state daqp_update_ldp with
#     the new f and b (its R^-T f and b - M v, the counterparts of our u0 = K s and h = W - M u0)
#     and daqp_solve, timed together as `controller eval --bench` times ours. Ours also forms
#     K s and W(s), which DAQP is given.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${BIN:-target/release}"
HS=("$@")
ROUNDS="${ROUNDS:-5}"
[ ${#HS[@]} -eq 0 ] && HS=(1 10 20 30)
WORK="${WORK:-$(mktemp -d)}"
echo "work directory: $WORK" >&2
cat > "$WORK/base.toml" <<'TOML'
[expert]
r = [1e-3]
x_min = [-inf, -0.5]
x_max = [inf, 0.5]
[run]
driver = "expert"
duration = 60.0
t_cut = 0.0
TOML
"$BIN/mimic" run --config "$WORK/base.toml" --out "$WORK/loop" > "$WORK/loop.txt" 2>&1
python3 - "$WORK" <<'PY'
import csv, sys
w = sys.argv[1]
rows = list(csv.DictReader(open(f"{w}/loop/plant_log.csv")))
for name, keep in (("train", lambda t: t < 40.0), ("test", lambda t: t >= 40.0)):
    with open(f"{w}/X_{name}.csv", "w") as f:
        f.write("x0,x1,r\n")
        for r in rows:
            if keep(float(r["t"])):
                f.write(f"{r['x0']},{r['x1']},{r['r0']}\n")
PY
DAQP_C="$(scripts/daqp_c_build.sh)"
printf '%3s | %9s %9s %9s | %8s %8s | %8s %8s | %18s | %8s %8s | %18s | %s\n' H max p99 median ours_p50 ours_p99 \
  daqp_p50 daqp_p99 "ours/daqp" daqp_c50 daqp_c99 "ours/daqp_c" "plan diff"
for H in "${HS[@]}"; do
  cfg="$WORK/h$H.toml"
  sed '/^\[run\]/,$d' "$WORK/base.toml" > "$cfg"
  printf '[learner]\nhorizon = %s\n' "$H" >> "$cfg"
  "$BIN/trainer" expert --config "$cfg" --states "$WORK/X_train.csv" --out "$WORK/D_train_h$H.csv" \
    --constraints-out "$WORK/C_h$H.toml" > /dev/null
  "$BIN/trainer" expert --config "$cfg" --states "$WORK/X_test.csv" --out "$WORK/D_test_h$H.csv" > /dev/null
  "$BIN/trainer" fit --data "$WORK/D_train_h$H.csv" --constraints "$WORK/C_h$H.toml" --out "$WORK/THETA_h$H.json" \
    > "$WORK/fit_h$H.json"
  python3 - "$WORK" "$H" <<'PY'
import csv, sys
w, h = sys.argv[1], sys.argv[2]
rows = list(csv.DictReader(open(f"{w}/D_test_h{h}.csv")))
s_cols = [c for c in rows[0] if c.startswith("s")]
with open(f"{w}/S_test_h{h}.csv", "w") as f:
    f.write(",".join(s_cols) + "\n")
    for r in rows:
        f.write(",".join(r[c] for c in s_cols) + "\n")
PY
  # Alternated rounds: this VM's speed drifts between runs of the same binary, a ratio within
  # one round does not.
  for round in $(seq 1 "$ROUNDS"); do
    "$BIN/controller" eval --theta "$WORK/THETA_h$H.json" --constraints "$WORK/C_h$H.toml" \
      --states "$WORK/S_test_h$H.csv" --out "$WORK/U_h$H.csv" --bench 20 --dump-qps "$WORK/qps_h$H.json" \
      > "$WORK/eval_h$H.$round.json"
    python3 scripts/horizon_daqp.py --passes=20 "$WORK/qps_h$H.json" > "$WORK/daqp_h$H.$round.json"
    python3 scripts/horizon_daqp.py --text="$WORK/qps_h$H.txt" "$WORK/qps_h$H.json"
    "$DAQP_C" "$WORK/qps_h$H.txt" 20 > "$WORK/daqp_c_h$H.$round.json"
  done
  python3 - "$WORK" "$H" "$ROUNDS" <<'PY'
import csv, json, sys
w, h = sys.argv[1], sys.argv[2]
expert = [float(r["u0"]) for r in csv.DictReader(open(f"{w}/D_test_h{h}.csv"))]
learner = [float(r["u0"]) for r in csv.DictReader(open(f"{w}/U_h{h}.csv"))]
err = sorted(abs(a - b) for a, b in zip(expert, learner))
pick = lambda q: err[round((len(err) - 1) * q)]
rounds = int(sys.argv[3])
ours = [json.loads(open(f"{w}/eval_h{h}.{r}.json").read().strip().splitlines()[-1]) for r in range(1, rounds + 1)]
daqp = [json.loads(open(f"{w}/daqp_h{h}.{r}.json").read()) for r in range(1, rounds + 1)]
daqp_c = [json.loads(open(f"{w}/daqp_c_h{h}.{r}.json").read()) for r in range(1, rounds + 1)]
median = lambda v: sorted(v)[len(v) // 2]
ratios = [o["p50_ns"] / d["daqp_warm_p50_ns"] for o, d in zip(ours, daqp)]
ratios_c = [o["p50_ns"] / d["update_and_solve_p50_ns"] for o, d in zip(ours, daqp_c)]
plan_diff = max(daqp[0]["max_plan_difference"], daqp_c[0]["max_plan_difference"])
print(f"{h:>3} | {err[-1]:9.2e} {pick(.99):9.2e} {pick(.5):9.2e} | {median([o['p50_ns'] for o in ours]):8} "
      f"{median([o['p99_ns'] for o in ours]):8} | {median([d['daqp_warm_p50_ns'] for d in daqp]):8.0f} "
      f"{median([d['daqp_warm_p99_ns'] for d in daqp]):8.0f} | {median(ratios):6.2f} ({min(ratios):.2f}–{max(ratios):.2f}) | "
      f"{median([d['update_and_solve_p50_ns'] for d in daqp_c]):8.0f} "
      f"{median([d['update_and_solve_p99_ns'] for d in daqp_c]):8.0f} | "
      f"{median(ratios_c):6.2f} ({min(ratios_c):.2f}–{max(ratios_c):.2f}) | {plan_diff:.1e}")
PY
done
echo "(input error |u_learner - u_expert| on the held-out 20 s, volts; solve times in ns, medians of $ROUNDS alternated rounds; ratios = ours / DAQP's p50 within a round, median (range); daqp_c = DAQP's update and solve, timed as ours)"
