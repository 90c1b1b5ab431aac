# The five evaluations of every lever network in docs/experiments.md (Triangulation, the
# tri-hold levers): reports/scale's starts at N = 5 and 9 (10 of 60 s), N = 20 (5 of 90 s) and
# its hold row (hold-row-NAME.toml). Waits for runs/tri-hold-NAME to finish training first.
# usage: bash experiments/tri-hold/evaluate-lever.sh NAME [WORKERS]
set -e
r=$1; w=${2:-1}
cd "$(dirname "$0")/../.."
while ! python3 -c "import json,sys; d=json.load(open('runs/tri-hold-$r/train_summary.json')); sys.exit(0 if d['invocations'][-1].get('finished') else 1)" 2>/dev/null; do sleep 10; done
cp runs/tri-hold-$r/policy.pt runs/tri-hold-$r.pt
sha256sum runs/tri-hold-$r.pt
P=runs/tri-hold-$r.pt; O=experiments/tri-hold/report-hold-$r
export OMP_NUM_THREADS=1
.venv/bin/python -m bulletform evaluate --policy $P --num-robots 5 --trials 10 --duration 60 --seed 1500 --out $O --workers $w --no-figures --resume
.venv/bin/python -m bulletform evaluate --policy $P --num-robots 9 --trials 10 --duration 60 --seed 1900 --out $O --workers $w --no-figures --resume
.venv/bin/python -m bulletform evaluate --config experiments/tri-hold/hold-row-$r.toml --out experiments/tri-hold/report-hold-row-$r --resume --no-figures --workers $w
.venv/bin/python -m bulletform evaluate --policy $P --num-robots 20 --trials 5 --duration 90 --seed 3000 --out $O --workers $w --no-figures --resume
echo EVALDONE
