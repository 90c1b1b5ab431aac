#!/usr/bin/env bash
# Evaluations of reports/tri-mean/README.md: kept policies of runs/tri-mean (train/quick-triangulation-mean.toml)
# on the 8 validation starts of the earlier triangulation comparisons (seeds 7000-7007, 60 s).
# Usage: bash experiments/tri-mean/run.sh EPISODE N   (e.g. 250 9); writes reports/tri-mean/nN-epEPISODE.jsonl
set -euo pipefail
ep=$(printf "%04d" "$1"); n=$2
out=$(mktemp -d)
.venv/bin/python -m bulletform.evaluate --policy "runs/tri-mean/policies/ep${ep}.pt" \
  --num-robots "$n" --trials 8 --duration 60 --seed 7000 --workers 2 --no-figures --out "$out"
cp "$out/trials.jsonl" "reports/tri-mean/n${n}-ep$1.jsonl"
.venv/bin/python - "reports/tri-mean/n${n}-ep$1.jsonl" <<'PY'
import json, statistics, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
e = [100 * r["group_error"] for r in sorted(rows, key=lambda r: r["seed"])]
print(" ".join(f"{x:.2f}" for x in e), f"| median {statistics.median(e):.2f} | mean {statistics.mean(e):.2f}",
      f"| success@10 {sum(r['success_10'] for r in rows)} / {len(rows)}")
PY
