#!/usr/bin/env bash
# Two rigs and one pooled trainer on this host, as on a real split: per rig a plant and a
# controller in the rig's namespace and a bridge beside them; on the "trainer host" one bridge
# per rig and one `trainer run --pool` for both, all over Zenoh on loopback (explicit endpoints,
# scouting off). Prints, per rig, the samples without advice from t = 1 s (plant_log.csv,
# column u_expert0), the plant's misses, the learner's largest input error from t = 10 s (the
# trainer's log), and the trainer's samples and pooled fits.
#
#   scripts/pool_rehearsal.sh [--mode realtime|lockstep] [--rate HZ] [--duration S] [--out DIR]
#                             [--config FILE]   (every process's configuration)
#
# Needs the release binaries (cargo build --release --workspace --bins).
set -euo pipefail
mode=realtime rate=50 duration=60 out=out/pool config=()
while [ $# -gt 0 ]; do
  case "$1" in
    --mode) mode=$2; shift 2 ;;
    --rate) rate=$2; shift 2 ;;
    --duration) duration=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --config) config=(--config "$2"); shift 2 ;;
    *) echo "error: unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
bin=target/release
for b in plant_sim controller trainer bridge; do
  [ -x "$bin/$b" ] || { echo "error: $bin/$b is missing: cargo build --release --workspace --bins" >&2; exit 1; }
done
mkdir -p "$out"
tag="pool$$"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
ports=("$(free_port)" "$(free_port)")
pids=()
stop_all() { for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done; wait "${pids[@]}" 2>/dev/null || true; }
trap stop_all EXIT
wait_for() { for _ in $(seq 300); do [ -e "$1" ] && return 0; sleep 0.1; done; echo "error: $1 did not appear" >&2; exit 1; }
rm -f "$out"/*.ready

for i in 0 1; do
  "$bin/bridge" run "${config[@]}" --namespace "${tag}r$i" --side rig --listen "tcp/127.0.0.1:${ports[$i]}" \
    --report "$out/bridge_rig$i.json" > "$out/bridge_rig$i.log" 2>&1 & pids+=($!)
  "$bin/bridge" run "${config[@]}" --namespace "${tag}t$i" --side trainer --rig "${tag}r$i" \
    --connect "tcp/127.0.0.1:${ports[0]}" --connect "tcp/127.0.0.1:${ports[1]}" \
    --report "$out/bridge_trainer$i.json" > "$out/bridge_trainer$i.log" 2>&1 & pids+=($!)
done
"$bin/trainer" run "${config[@]}" --namespace "${tag}t0" --pool "${tag}t1" --mode "$mode" \
  --report "$out/trainer.json" --log "$out/trainer_log.csv" --ready-file "$out/trainer.ready" \
  > "$out/trainer.log" 2>&1 & pids+=($!)
wait_for "$out/trainer.ready"
for i in 0 1; do
  "$bin/controller" run "${config[@]}" --namespace "${tag}r$i" --ready-file "$out/controller$i.ready" \
    --report "$out/controller$i.json" > "$out/controller$i.log" 2>&1 & pids+=($!)
  wait_for "$out/controller$i.ready"
done
# The bridges of each rig meet before the plants start.
sleep 2
plants=()
for i in 0 1; do
  "$bin/plant_sim" run "${config[@]}" --namespace "${tag}r$i" --mode "$mode" --rate "$rate" --duration "$duration" \
    --wait-trainer --report "$out/plant$i.json" --log "$out/plant_log$i.csv" > "$out/plant$i.log" 2>&1 &
  plants+=($!)
done
for p in "${plants[@]}"; do wait "$p"; done
stop_all
trap - EXIT

python3 - "$out" "$tag" <<'PY'
import csv, json, math, sys
out, tag = sys.argv[1], sys.argv[2]
for i in (0, 1):
    rows = list(csv.DictReader(open(f"{out}/plant_log{i}.csv")))
    late = [r for r in rows if float(r["t"]) >= 1.0]
    without = [float(r["t"]) for r in late if r["u_expert0"] == "" or math.isnan(float(r["u_expert0"]))]
    plant = json.load(open(f"{out}/plant{i}.json"))
    trainer = json.load(open(f"{out}/trainer.{tag}t{i}.json"))
    fits = trainer["fits"]
    log = list(csv.DictReader(open(f"{out}/trainer_log.{tag}t{i}.csv")))
    errors = [float(r["input_error"]) for r in log if r["input_error"] != "" and float(r["t"]) >= 10.0]
    worst = f"{max(errors):.1e} V" if errors else "none measured"
    span = f" (t = {without[0]:.2f}-{without[-1]:.2f} s)" if without else ""
    print(f"rig {i}: {len(without)} of {len(late)} samples from t = 1 s without advice{span}; "
          f"plant misses {plant['misses']}; input error from t = 10 s up to {worst}; trainer samples {trainer['samples']}, "
          f"skipped {trainer['skipped_states']}, fits {fits['count']} ({fits['from_pool']} from the other rig), "
          f"last fit on {fits['last_samples']} rows; theta version {trainer['theta_versions']['last']}")
PY
