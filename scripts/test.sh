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

cargo test --workspace "$@"
