#!/usr/bin/env bash
# The README's first command: SIEVE end to end on the embedded Meta-World dataset.
set -euo pipefail
BIN=${1:-.venv/bin}
OUT=${2:-runs/demo}
DATA=$("$BIN/python" -c "import sieve.io.embedded as d; print(d.default_dataset_path())")
"$BIN/sieve" inspect "$DATA"
"$BIN/sieve" segment "$DATA" --out "$OUT/segments"
"$BIN/sieve" select "$DATA" --budget 0.5 --out "$OUT/select" --report
"$BIN/sieve" export "$DATA" --selection "$OUT/select/selection.json" --out "$OUT/subset" --overwrite
echo "done: selection in $OUT/select (open $OUT/select/report.html), subset dataset in $OUT/subset"
