#!/usr/bin/env bash
# `trainer fit` (LMI (17)) against the same LMI written in cvxpy and solved by Clarabel
# (scripts/cvxpy_lmi.py), on helicopter data labelled by `trainer expert`.
#
#   scripts/compare_lmi_cvxpy.sh [T ...]        (default: 1000 5000)
#   FORMS="soc psd" scripts/compare_lmi_cvxpy.sh   (cvxpy forms to run; psd compiles one bmat per
#                                                  sample and takes minutes at T = 5000)
#
# Needs: pip install cvxpy clarabel numpy. Builds trainer in release into $CARGO_TARGET_DIR
# (default /work/target-trainer). For each T: T states around the references ±0.2 rad spread
# like a closed loop (angle r + N(0, 0.15²), rate N(0, 0.4²), about a third saturating the
# ±24 V box), 500 held-out states likewise; the wall time of `trainer fit` end to end (process
# start to exit, as a user sees it) against the wall time of cvxpy's problem.solve() (compile +
# solve), and the largest input difference of the two policies on the held-out states.
set -euo pipefail
cd "$(dirname "$0")/.."
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-/work/target-trainer}"
cargo build --release -q -p trainer
TRAINER="$CARGO_TARGET_DIR/release/trainer"
FORMS="${FORMS:-soc psd}"
SIZES=("$@")
[ ${#SIZES[@]} -eq 0 ] && SIZES=(1000 5000)
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT

gen_states() { # count seed file
  python3 - "$1" "$2" "$3" <<'EOF'
import sys
import numpy as np
n, seed, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rng = np.random.default_rng(seed)
with open(path, "w") as f:
    f.write("x0,x1,r\n")
    for _ in range(n):
        r = rng.choice([-0.2, 0.2])
        f.write(f"{r + rng.normal(0, 0.15)},{rng.normal(0, 0.4)},{r}\n")
EOF
}

gen_states 500 99 "$WORK/Xtest.csv"
"$TRAINER" expert --states "$WORK/Xtest.csv" --out "$WORK/Dtest.csv" >/dev/null
echo "T | trainer fit (end to end) | cvxpy form | cvxpy solve() wall | clarabel in cvxpy | ratio | cvxpy status | max |Δu| held-out"
for T in "${SIZES[@]}"; do
  gen_states "$T" "$T" "$WORK/X$T.csv"
  "$TRAINER" expert --states "$WORK/X$T.csv" --out "$WORK/D$T.csv" --constraints-out "$WORK/C.toml" >/dev/null
  # Best of 3 end-to-end runs (process start, CSV read, fit, θ write, exit).
  best=""
  for _ in 1 2 3; do
    t0=$(date +%s.%N)
    "$TRAINER" fit --data "$WORK/D$T.csv" --constraints "$WORK/C.toml" --out "$WORK/theta$T.json" >"$WORK/fit$T.json"
    t1=$(date +%s.%N)
    el=$(echo "$t1 - $t0" | bc -l)
    if [ -z "$best" ] || [ "$(echo "$el < $best" | bc -l)" = 1 ]; then best=$el; fi
  done
  status=$(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['status'])" "$WORK/fit$T.json")
  for form in $FORMS; do
    python3 -W ignore scripts/cvxpy_lmi.py --data "$WORK/D$T.csv" --constraints "$WORK/C.toml" --form "$form" \
      --compare "$WORK/theta$T.json" --eval-data "$WORK/Dtest.csv" >"$WORK/cvx$T$form.json" || true
    python3 - "$T" "$best" "$status" "$WORK/cvx$T$form.json" <<'EOF'
import json, sys
T, fit, status, path = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]
c = json.load(open(path))
print(f"{T} | {fit:.3f} s ({status}) | {c['form']} | {c['wall_time']:.3f} s | {c['solver_time']:.3f} s "
      f"({c['iterations']} it) | {c['wall_time'] / fit:.1f}x | {c['status']} | {c.get('policy_max_diff', float('nan')):.2e} V")
EOF
  done
done
