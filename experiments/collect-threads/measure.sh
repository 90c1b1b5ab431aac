#!/bin/bash
# One torch thread or two for the trainer on the 2-core machine with nothing else running, side
# by side on the same episodes of three of the recipe's stages, each from trained weights so
# that the learner drives as it does mid-run:
#   A: experiments/tri-finetune/control.toml (the recipe's last-stage settings, sizes 4-20, 4 episodes)
#   B: train/quick-triangulation-mean.toml from triangulation-paper at beta 0.35 (stage 1 mid-run, 8 episodes)
#   S: experiments/collect-threads/stage2.toml (stage 2 from the recipe rerun's episode 300, 16
#      episodes, seeds 0 and 1; needs runs/triangulation/policies/ep0300.pt)
# On 2026-12-25 A and B also ran with threads = 2 and collect_threads = 1 (one thread while
# collecting; commit 0d70ec5, reverted since: slower than two throughout).
# Usage: bash experiments/collect-threads/measure.sh OUT_DIR   (run dirs and logs under OUT_DIR)
set -euo pipefail
out=${1:?usage: measure.sh OUT_DIR}
mkdir -p "$out"
source "$(dirname "$0")/../collect-ahead/timed_run.sh"  # run NAME CONFIG EPISODES [--set ...]
A=(experiments/tri-finetune/control.toml 4)
B=(train/quick-triangulation-mean.toml 8 --set init_policy=triangulation-paper --set beta_start=0.35)
S=(experiments/collect-threads/stage2.toml 16)
for arm in A B; do
  declare -n args=$arm
  run "$arm-1t" "${args[@]}" --set threads=1
  run "$arm-2t" "${args[@]}" --set threads=2
done
run S-1t "${S[@]}" --set threads=1 --set seed=0
run S-2t "${S[@]}" --set threads=2 --set seed=0
run S-2t-s1 "${S[@]}" --set threads=2 --set seed=1
run S-1t-s1 "${S[@]}" --set threads=1 --set seed=1
python experiments/collect-ahead/summarize.py "$out"/{A-1t,A-2t,B-1t,B-2t,S-1t,S-2t,S-1t-s1,S-2t-s1}
