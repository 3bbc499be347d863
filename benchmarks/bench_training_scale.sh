#!/usr/bin/env bash
# Training from a dataset folder and from tar shards, in one process and in two torchrun
# processes (gloo), on the same data with the same settings: does each give the same accuracy
# within noise, and what does each cost? docs/scale.md quotes the table this prints.
#
#   bash benchmarks/bench_training_scale.sh DATA OUT [EPOCHS] [SIZE]
#
# DATA is a dataset folder made by `teeter generate`; OUT gets the shards ($PER_SHARD scenes each,
# default 250; at least one shard per process) and four run folders.
set -euo pipefail
data=${1:?usage: bench_training_scale.sh DATA OUT [EPOCHS] [SIZE]}
out=${2:?usage: bench_training_scale.sh DATA OUT [EPOCHS] [SIZE]}
epochs=${3:-10}
size=${4:-64}
common=(--epochs "$epochs" --size "$size" --quiet --device cpu)
export OMP_NUM_THREADS=1
mkdir -p "$out"
[ -f "$out/shards/shards.json" ] || teeter shards "$data" --out "$out/shards" --per-shard "${PER_SHARD:-250}" --quiet
run() {  # name, then the command
    local name=$1
    shift
    [ -f "$out/$name/eval.json" ] || { /usr/bin/time -f "%e" -o "$out/$name.wall" "$@" >"$out/$name.log" 2>&1; }
}
run folder-1 teeter train --data "$data" --out "$out/folder-1" "${common[@]}"
run shards-1 teeter train --data "$out/shards" --out "$out/shards-1" "${common[@]}"
run folder-2 torchrun --standalone --nproc-per-node 2 -m teeter train --data "$data" --out "$out/folder-2" "${common[@]}"
run shards-2 torchrun --standalone --nproc-per-node 2 -m teeter train --data "$out/shards" --out "$out/shards-2" "${common[@]}"
python3 - "$out" <<'EOF'
import json, sys
from pathlib import Path

out = Path(sys.argv[1])
print("| source | processes | test accuracy (95% CI) | ROC-AUC | n | best epoch | wall (s) |")
print("|---|---|---|---|---|---|---|")
for name in ("folder-1", "shards-1", "folder-2", "shards-2"):
    ev = json.loads((out / name / "eval.json").read_text())
    m, (lo, hi) = ev["pooled"], ev["pooled"]["ci95"]
    wall = (out / f"{name}.wall").read_text().split()[-1] if (out / f"{name}.wall").exists() else "?"
    source, procs = name.split("-")
    print(f"| {source} | {procs} | {100 * m['accuracy']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}) "
          f"| {m['roc_auc']:.3f} | {m['n']} | {ev['best_epoch']} | {wall} |")
EOF
