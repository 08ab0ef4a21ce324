#!/usr/bin/env bash
# The main job: builds everything in release mode and runs `mimic` (the launcher) with the
# paper's defaults. Arguments are passed to `mimic` (try --help).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/setup.sh
cargo build --release --workspace --bins
exec target/release/mimic "$@"
