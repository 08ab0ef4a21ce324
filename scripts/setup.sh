#!/usr/bin/env bash
# One-time set-up, sourced by run.sh and test.sh: checks Rust and installs the one system
# library mimic needs. clarabel's SDP cones (the trainer's LMI (17)) use LAPACK, which we take
# from Debian's OpenBLAS; nothing else is needed outside cargo.
set -euo pipefail

if ! command -v cargo >/dev/null 2>&1; then
  echo "error: cargo not found. mimic needs a Rust toolchain (1.80 or newer): https://rustup.rs" >&2
  exit 1
fi

have_openblas() {
  # The linker needs the unversioned libopenblas.so, which only the -dev package provides.
  ldconfig -p 2>/dev/null | grep -q 'libopenblas\.so ' ||
    ls /usr/lib/*/libopenblas.so /usr/lib/libopenblas.so >/dev/null 2>&1
}

if ! have_openblas; then
  echo "mimic: installing libopenblas-dev (LAPACK for clarabel's SDP cones)..." >&2
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenblas-dev >/dev/null
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null && command -v apt-get >/dev/null 2>&1; then
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenblas-dev >/dev/null
  fi
  if ! have_openblas; then
    cat >&2 <<'MSG'
error: mimic needs the system OpenBLAS (LAPACK for clarabel's SDP cones) and could not install it.
Install it and run this command again:
    sudo apt-get install -y libopenblas-dev
(on Fedora: sudo dnf install openblas-devel; on Arch: sudo pacman -S openblas)
MSG
    exit 1
  fi
fi
