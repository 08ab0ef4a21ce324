#!/usr/bin/env bash
# Live-system latency at 1 kHz in the configurations of BENCHMARKS.md ("Wake-up modes"): runs
# `mimic run --mode realtime --rate 1000 --duration 200` (10 000 ticks) per configuration and
# prints controller compute, state -> action latency, the plant's tick and notify, the
# controller's CPU time and the misses by cause, from the processes' JSON reports.
#
#   scripts/bench_live.sh THETA.json [CONFIG…]
#
# Controller and plant only (fixed θ): event (the build's default), event-rehearse,
# event-no-rehearse, time-triggered, spin, event-pinned, tt-pinned.
# Full system (trainer in the loop): A (defaults), A-rehearse, A-no-rehearse, T (time-triggered), E (T pinned),
# F (E + SCHED_FIFO 80 and locked memory for controller and plant), G (F with event wake-up),
# H (G with the trainer on the controller's CPU, below its priority). Default: all of them. Needs release binaries (cargo build --release --workspace --bins),
# python3, and root (or CAP_SYS_NICE, CAP_IPC_LOCK) for F and G's priorities.
set -euo pipefail
theta=${1:?usage: scripts/bench_live.sh THETA.json [CONFIG…]}
shift
configs=("$@")
[ ${#configs[@]} -gt 0 ] || configs=(event time-triggered spin event-pinned tt-pinned A T E F G H)
bin=${MIMIC_BIN_DIR:-target/release}
out_root=$(mktemp -d)
rt="--rt-priority 80 --lock-memory"
for cfg in "${configs[@]}"; do
  trainer=()
  launch=()
  case $cfg in
    event) args=() ;;
    # The event wake-up with and without the rehearsal, whatever the build's default.
    event-rehearse) args=(--controller-args "--event --rehearse") ;;
    event-no-rehearse) args=(--controller-args "--event --no-rehearse") ;;
    A-rehearse) args=(--controller-args "--event --rehearse"); trainer=(x) ;;
    A-no-rehearse) args=(--controller-args "--event --no-rehearse"); trainer=(x) ;;
    time-triggered) args=(--controller-args "--time-triggered") ;;
    spin) args=(--controller-args "--spin") ;;
    event-pinned) args=(--controller-args "--cpu 1" --plant-args "--cpu 0") ;;
    tt-pinned) args=(--controller-args "--time-triggered --cpu 1" --plant-args "--cpu 0") ;;
    A) args=(); trainer=(x) ;;
    T) args=(--controller-args "--time-triggered"); trainer=(x) ;;
    E) args=(--controller-args "--time-triggered --cpu 1" --plant-args "--cpu 0"); trainer=(x) ;;
    F) args=(--controller-args "--time-triggered --cpu 1 $rt" --plant-args "--cpu 0 $rt"); trainer=(x) ;;
    G) args=(--controller-args "--cpu 1 $rt" --plant-args "--cpu 0 $rt"); trainer=(x) ;;
    # The launcher's affinity is inherited by the trainer (controller and plant set their own).
    H) args=(--controller-args "--cpu 1 $rt" --plant-args "--cpu 0 $rt"); trainer=(x); launch=(taskset -c 1) ;;
    *) echo "unknown configuration $cfg" >&2; exit 2 ;;
  esac
  [ ${#trainer[@]} -gt 0 ] || args+=(--no-trainer)
  out="$out_root/$cfg"
  "${launch[@]}" "$bin/mimic" run --mode realtime --rate 1000 --duration 200 --theta "$theta" --out "$out" "${args[@]}" >/dev/null 2>&1
  python3 - "$out" "$cfg" <<'PY'
import json, sys
out, cfg = sys.argv[1:]
c = json.load(open(out + "/controller_report.json"))
p = json.load(open(out + "/plant_report.json"))
q = lambda d: " / ".join(str(d[k]) for k in ("p50_ns", "p99_ns", "p999_ns", "max_ns"))
m = c["deadline_misses"]
print(f"{cfg}: ticks {c['ticks']}, compute {q(c['compute_ns'])}, state->action {q(c['latency_ns'])}, "
      f"plant tick p50 {p['tick_ns']['p50']} (notify {p['notify_ns']['p50']}), controller CPU {c['cpu_s']:.2f} s, "
      f"plant misses {p['misses']}, controller-side misses {m['controller_late']} / {m['scheduler_late']} "
      f"(preempted {m['preempted']}) / {m['plant_late']}")
PY
done
rm -rf "$out_root"
