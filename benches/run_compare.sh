#!/usr/bin/env bash
# Side-by-side benchmark against immrax in its own virtual environment (immrax pins JAX; keeping
# it out of the main environment keeps the library's dependencies clean).
#   bash benches/run_compare.sh [--reps N] [--json FILE] [--only W1,W2,W3,W4,floor,scale]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${REACHBOX_BENCH_VENV:-.venv-bench}
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
"$VENV/bin/pip" install -q "immrax==0.3.8"
"$VENV/bin/pip" install -q .
"$VENV/bin/python" benches/compare_immrax.py "$@"
