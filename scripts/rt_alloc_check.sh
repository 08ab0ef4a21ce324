#!/usr/bin/env bash
# The controller's real-time thread allocates nothing after start-up, seen from outside: runs
# plant_sim at 1 kHz realtime and the controller with scripts/malloc_count.c preloaded, pushes
# θ every 200 ms, and fails if the allocations counted on the controller's main thread (its
# loop's thread) grow between a sample taken after start-up and the end of a 20 s run.
#
#   scripts/rt_alloc_check.sh            (binaries from $MIMIC_BIN_DIR, default target/debug)
#
# MALLOC_COUNT_TRACE_AFTER=N also prints a backtrace for each main-thread allocation after the
# N-th (to find them) into the controller's log, which RT_ALLOC_LOG=FILE keeps. Run by
# scripts/test.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${MIMIC_BIN_DIR:-target/debug}
run_s=${RT_ALLOC_RUN_S:-20}
work=$(mktemp -d)
ns="rt-alloc-$$"
pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
  wait 2>/dev/null || true
  if [ -n "${RT_ALLOC_LOG:-}" ]; then cp "$work/controller.log" "$RT_ALLOC_LOG"; fi
  rm -rf "$work"
}
trap cleanup EXIT

gcc -O2 -shared -fPIC -o "$work/malloc_count.so" scripts/malloc_count.c
# u = −30·(θ − r) − 0.1·θ̇ on the helicopter's features [x; x − x_r; x_r].
echo '{"theta_su": [[0.0], [0.1], [30.0], [0.0], [0.0], [0.0]], "theta_uu": [[1.0]]}' >"$work/theta.json"
counts="$work/counts"
main_thread_count() { od -An -t u8 -N 8 "$counts" | tr -d ' '; }

LD_PRELOAD="$work/malloc_count.so" MALLOC_COUNT_FILE="$counts" \
  "$bin/controller" run --namespace "$ns" --theta "$work/theta.json" --theta-wait-ms 0 \
  --ready-file "$work/ready" --report "$work/controller_report.json" 2>"$work/controller.log" &
pids+=($!)
for _ in $(seq 200); do [ -e "$work/ready" ] && break; sleep 0.05; done
[ -e "$work/ready" ] || { echo "error: the controller did not start" >&2; cat "$work/controller.log" >&2; exit 1; }
# 50 simulated seconds per wall second at 1 kHz (Ts = 20 ms): more than the run needs.
"$bin/plant_sim" run --namespace "$ns" --mode realtime --rate 1000 --duration $((50 * (run_s + 20))) \
  >/dev/null 2>"$work/plant.log" &
pids+=($!)

push() { "$bin/trainer" push --namespace "$ns" "$work/theta.json" >/dev/null 2>>"$work/push.log"; }
# Start-up: the first states, the first θ pushes and telemetry windows (connections made once).
for _ in 1 2 3 4 5; do push; sleep 0.2; done
sleep 1
start=$(main_thread_count)
pushes=0
end_at=$((SECONDS + run_s))
while [ $SECONDS -lt $end_at ]; do
  push
  pushes=$((pushes + 1))
  sleep 0.2
done
end=$(main_thread_count)
kill -INT "${pids[0]}"
wait "${pids[0]}" || true
field() { grep -o "\"$1\": [0-9]*" "$work/controller_report.json" | head -1 | grep -o '[0-9]*$' || echo "?"; }
grown=$((end - start))
echo "rt_alloc_check: controller main thread: $start allocations after start-up, $end after ${run_s} s" \
  "($pushes θ pushes, $(field theta_swaps) θ swaps, $(field ticks) ticks): +$grown;" \
  "the loop's pool blocks: $(field loop_pool_allocations) outside ticks, $(field tick_pool_allocations) in ticks"
if [ "$grown" -ne 0 ]; then
  echo "error: the controller's real-time thread allocated $grown times after start-up" >&2
  exit 1
fi
