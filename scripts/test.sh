#!/usr/bin/env bash
# The whole test suite: unit, property, end-to-end. README's test command; CI runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh

# The hard loop must stay small and deterministic: no clarabel, no BLAS in the controller.
if cargo tree -p controller -e normal --prefix none 2>/dev/null | grep -Eiq '^(clarabel|blas|lapack|openblas)'; then
  echo "error: the controller crate depends on clarabel or BLAS:" >&2
  cargo tree -p controller -e normal -i clarabel >&2 || true
  exit 1
fi

# The hard loop never touches the network: no Zenoh in the controller or the plant (the bridge
# alone links it).
for crate in controller plant_sim; do
  if cargo tree -p $crate -e normal --prefix none 2>/dev/null | grep -Eiq '^zenoh'; then
    echo "error: the $crate crate depends on zenoh:" >&2
    cargo tree -p $crate -e normal -i zenoh >&2 || true
    exit 1
  fi
done

# The learner must build without std and without an allocator: a no_std static library with its
# own panic handler calls it (learner/no_std_check). std anywhere below the learner makes that
# build fail with a duplicate `panic_impl`, an allocation with a missing global allocator.
CARGO_TARGET_DIR=target/no_std_check cargo build --quiet --manifest-path learner/no_std_check/Cargo.toml
# And its dependencies are the intended no_std ones, none of them with its std feature on.
learner_deps=$(cargo tree -p learner -e normal,no-proc-macro --no-default-features --prefix none -f '{p} [{f}]')
if echo "$learner_deps" | grep -Ev '^(learner|libm|thiserror) ' >&2 || echo "$learner_deps" | grep -E '[[,]std[],]' >&2; then
  echo "error: the learner depends on a crate that is not one of its intended no_std dependencies (above)" >&2
  exit 1
fi

# The bridge's TLS test makes its certificates with openssl.
if ! command -v openssl >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "mimic: installing openssl (for the bridge's TLS test certificates)..." >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq openssl >/dev/null
fi

cargo test --workspace "$@"

# The controller's real-time thread never calls malloc after start-up, seen from outside
# (LD_PRELOAD counter, 20 s at 1 kHz with θ pushed every 200 ms; needs gcc).
if ! command -v gcc >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "mimic: installing gcc (for scripts/rt_alloc_check.sh's malloc counter)..." >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc >/dev/null
fi
if command -v gcc >/dev/null 2>&1; then
  profile=debug
  for arg in "$@"; do [ "$arg" = --release ] && profile=release; done
  # After the whole workspace's tests, the binaries they ran (cargo test builds every package's
  # binaries for its integration tests): a plain cargo build would resolve the dependencies'
  # features without the dev-dependencies and compile much of the tree again. After a part of
  # them (other arguments), the binaries are built.
  if [ $# -gt 0 ] && [ "$*" != --release ]; then
    if [ $profile = release ]; then cargo build --release --workspace --bins; else cargo build --workspace --bins; fi
  fi
  MIMIC_BIN_DIR=${MIMIC_BIN_DIR:-target/$profile} scripts/rt_alloc_check.sh
else
  echo "error: scripts/rt_alloc_check.sh needs gcc (apt-get install gcc)" >&2
  exit 1
fi

# The classifier behind BENCHMARKS.md's slow-tick tables (scripts/slow_ticks.py).
if ! command -v python3 >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "mimic: installing python3 (for scripts/test_slow_ticks.py)..." >&2
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3 >/dev/null
fi
command -v python3 >/dev/null 2>&1 || { echo "error: the tests need python3 (scripts/test_slow_ticks.py)" >&2; exit 1; }
python3 scripts/test_slow_ticks.py
