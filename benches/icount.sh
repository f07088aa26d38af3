#!/usr/bin/env bash
# Instruction counts (callgrind) of the engine's reference workloads, for a before / after table:
#   bash benches/icount.sh [SOURCE_TREE]   (default: this checkout)
# quad / bike: 1000 W2 / W1 tubes of 100 RK4 steps (benches/rust/examples/tube.rs); lanes: one W3
# batch of 4096 quadrotor tubes on one thread (examples/batch.rs). Valgrind has no AVX-512, so the
# lane loops run their AVX2 version.
set -euo pipefail
SRC=$(cd "${1:-$(dirname "$0")/..}" && pwd)
cd "$SRC"
cargo build -q --release -p reachbox-bench --example tube --example batch
count() {
  local out; out=$(mktemp)
  valgrind --tool=callgrind --callgrind-out-file="$out" "$@" >/dev/null 2>&1
  callgrind_annotate "$out" 2>/dev/null | awk '/PROGRAM TOTALS/ {gsub(",", "", $1); print $1}'
  rm -f "$out"
}
echo "quad  $(count target/release/examples/tube quad 1000)"
echo "bike  $(count target/release/examples/tube bike 1000)"
echo "lanes $(count target/release/examples/batch 1 1)"
