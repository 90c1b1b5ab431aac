# Sourced by experiments/collect-ahead/measure.sh and experiments/collect-threads/measure.sh:
#   run NAME CONFIG EPISODES [--set key=value ...]
# trains CONFIG for EPISODES into $out/NAME (log $out/NAME.log) with no evaluations, kept
# networks or weight average, and prints its wall time and peak RSS.
common=(--set eval_trials=0 --set average_kept=0 --set keep_every=0)
run() {
  local name=$1 config=$2 episodes=$3; shift 3
  /usr/bin/time -f "$name wall %e s, peak RSS %M kB" python -m bulletform train --config "$config" \
    --run-dir "$out/$name" --set episodes="$episodes" "${common[@]}" "$@" > "$out/$name.log" 2>&1
  tail -1 "$out/$name.log"
}
