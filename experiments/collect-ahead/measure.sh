#!/bin/bash
# collect_ahead's wall time against the trainer's default (in-process collection, 2 torch
# threads) on the 2-core machine, nothing else running: a few episodes of two of the recipe's
# stages' settings, each from trained weights so that the learner drives as it does mid-run.
#   A: experiments/tri-finetune/control.toml (the recipe's last-stage settings, sizes 4-20)
#   B: train/quick-triangulation-mean.toml from triangulation-paper at beta 0.35 (stage 1 mid-run)
# Usage: bash experiments/collect-ahead/measure.sh OUT_DIR   (run dirs and logs under OUT_DIR)
# (on 2026-12-25 the A-ahead-2t run was started by hand after the other four, with the same command)
set -euo pipefail
out=${1:?usage: measure.sh OUT_DIR}
mkdir -p "$out"
source "$(dirname "$0")/timed_run.sh"  # run NAME CONFIG EPISODES [--set ...]
run A-default experiments/tri-finetune/control.toml 4 --set threads=2
run A-ahead experiments/tri-finetune/control.toml 4 --set threads=1 --set collect_ahead=true
B=(--set init_policy=triangulation-paper --set beta_start=0.35)
run B-default train/quick-triangulation-mean.toml 8 "${B[@]}" --set threads=2
run B-ahead train/quick-triangulation-mean.toml 8 "${B[@]}" --set threads=1 --set collect_ahead=true
run A-ahead-2t experiments/tri-finetune/control.toml 4 --set threads=2 --set collect_ahead=true
python experiments/collect-ahead/summarize.py "$out"/A-default "$out"/A-ahead "$out"/A-ahead-2t "$out"/B-default "$out"/B-ahead
