#!/usr/bin/env bash
# Builds scripts/daqp_bench.c against DAQP's C sources (the sdist of the daqp wheel that
# scripts/horizon_daqp.py uses, fetched from PyPI once and checked by its sha256), with the
# wheel's own compiler flags, into target/daqp_bench/daqp_bench. Prints the binary's path.
set -euo pipefail
cd "$(dirname "$0")/.."
VERSION=0.11.0
SHA256=2f27baf18d2acca14186498e651b34e0bed455627e777d3fd8ba655e7e40f920
URL="https://files.pythonhosted.org/packages/c2/5d/6ae925a74c02e68a1356a49261dc42af98fa1cda75c16428e49cb7b1f0f9/daqp-$VERSION.tar.gz"
DIR=target/daqp_bench
mkdir -p "$DIR"
if [ ! -d "$DIR/daqp-$VERSION" ]; then
  curl -sSfL -o "$DIR/daqp-$VERSION.tar.gz" "$URL"
  echo "$SHA256  $DIR/daqp-$VERSION.tar.gz" | sha256sum -c --quiet
  tar xzf "$DIR/daqp-$VERSION.tar.gz" -C "$DIR"
fi
C="$DIR/daqp-$VERSION/csrc"
# The flags of the wheel's setup.py.
cc -O3 -DPROFILING -fassociative-math -fno-signed-zeros -fno-trapping-math -I"$C/include" \
  scripts/daqp_bench.c "$C"/src/*.c -lm -o "$DIR/daqp_bench"
echo "$DIR/daqp_bench"
