#!/usr/bin/env bash
# Runs the network benchmarks of sdevo (criterion) and of the PyTorch reference back to back on
# this machine and prints the BENCHMARKS.md table. PyTorch runs before and after the Rust
# benchmark and the faster of the two is kept, so both see the same machine load.
#   training/bench.sh [threads]        (default: 2)
set -euo pipefail
cd "$(dirname "$0")/.."
threads="${1:-2}"
py=training/.venv/bin/python
out="${TMPDIR:-/tmp}/sdevo_bench_torch"
"$py" training/bench_torch.py --threads "$threads" --json "$out.1.json"
RAYON_NUM_THREADS="$threads" cargo bench -p pipeline --bench net
"$py" training/bench_torch.py --threads "$threads" --json "$out.2.json"
"$py" - "$out.1.json" "$out.2.json" "$out.json" <<'PY'
import json, sys
a, b = (json.load(open(p)) for p in sys.argv[1:3])
json.dump({k: (min(a[k], b[k]) if isinstance(a[k], float) else a[k]) for k in a}, open(sys.argv[3], "w"))
PY
"$py" training/bench_report.py "$out.json"
