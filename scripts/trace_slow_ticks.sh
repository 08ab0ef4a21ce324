#!/usr/bin/env bash
# Runs a soak with the kernel tracing the controller's CPU, then says, for every slow tick in
# the controller's report (`slow_ticks`: compute above the 2 µs target), what the kernel did on
# that CPU inside its compute window: an interrupt, an IPI, a softirq, a switch away — or
# nothing, which leaves the hypervisor (a vCPU that did not run) or our own solve.
#
#   scripts/trace_slow_ticks.sh OUT_DIR [SOAK ARGS...]
#   scripts/trace_slow_ticks.sh out/trace 120 --cpu 1 --plant-cpu 0 --rt-priority 80 --trainer 1 --rehearse
#
# Needs root (tracefs) and a release build (`cargo build --release --workspace --bins
# --benches`). The trace uses trace_clock = mono, the clock of the report's stamps. Tracing
# costs each traced event a few hundred ns, so the run's own figures are not the untraced ones:
# classify with a traced run, measure with an untraced one. The ring buffer holds
# TRACE_BUFFER_MB (default 1024) MiB; a soak of more than about ten minutes overwrites its start
# (the classifier then reports the ticks it has no trace for).
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 1 ] || { sed -n 2,11p "$0" >&2; exit 2; }
out=$1
shift
cpu=1
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
  [ "${args[$i]}" = --cpu ] && cpu=${args[$((i + 1))]}
done
tracing=/sys/kernel/tracing
[ -d "$tracing/events" ] || mount -t tracefs nodev "$tracing" 2>/dev/null ||
  { echo "error: no tracefs at $tracing (run as root)" >&2; exit 1; }
soak=$(ls -t target/release/deps/soak-* 2>/dev/null | grep -v '\.d$' | head -1 || true)
[ -n "$soak" ] || { echo "error: no soak bench built: cargo build --release --workspace --bins --benches" >&2; exit 1; }
mkdir -p "$out"

# What this changes is put back at exit, also on failure: the buffer's memory above all.
saved_buffer_kb=$(cat "$tracing/buffer_size_kb" | grep -o '^[0-9]*' || echo 1408)
saved_clock=$(grep -o '\[[a-z0-9-]*\]' "$tracing/trace_clock" | tr -d '[]' || echo local)
saved_cpumask=$(cat "$tracing/tracing_cpumask")
stop_tracing() { echo 0 >"$tracing/tracing_on"; echo >"$tracing/set_event"; }
restore() {
  stop_tracing
  echo "$saved_buffer_kb" >"$tracing/buffer_size_kb"
  echo "$saved_clock" >"$tracing/trace_clock"
  echo "$saved_cpumask" >"$tracing/tracing_cpumask"
}
trap restore EXIT
echo 0 >"$tracing/tracing_on"
echo nop >"$tracing/current_tracer"
echo mono >"$tracing/trace_clock"
printf '%x' $((1 << cpu)) >"$tracing/tracing_cpumask"
echo $((${TRACE_BUFFER_MB:-1024} * 1024)) >"$tracing/buffer_size_kb"
echo >"$tracing/set_event"
for event in irq_vectors:local_timer_entry irq_vectors:local_timer_exit \
  irq_vectors:reschedule_entry irq_vectors:reschedule_exit \
  irq_vectors:call_function_entry irq_vectors:call_function_exit \
  irq_vectors:call_function_single_entry irq_vectors:call_function_single_exit \
  irq_vectors:irq_work_entry irq_vectors:irq_work_exit \
  irq_vectors:x86_platform_ipi_entry irq_vectors:x86_platform_ipi_exit \
  irq:irq_handler_entry irq:irq_handler_exit irq:softirq_entry irq:softirq_exit \
  sched:sched_switch nmi:nmi_handler tlb:tlb_flush; do
  echo "$event" >>"$tracing/set_event" 2>/dev/null || echo "note: this kernel has no event $event" >&2
done
echo >"$tracing/trace"
echo 1 >"$tracing/tracing_on"
MIMIC_BIN_DIR=${MIMIC_BIN_DIR:-$PWD/target/release} "$soak" "${args[@]}" --logs "$out" --json "$out/soak.json" | tee "$out/soak.txt"
stop_tracing
cat "$tracing/per_cpu/cpu$cpu/stats" >"$out/trace_stats.txt"
cat "$tracing/per_cpu/cpu$cpu/trace" >"$out/trace.txt"
python3 scripts/slow_ticks.py "$out/controller.json" "$out/trace.txt" | tee "$out/slow_ticks.txt"
