#!/usr/bin/env bash
# Issue 9 item 6: the seed's ablations (Tables 5-6 in shape) for hiermem-cpu, each trained with the same
# step budget and seed, its stop threshold calibrated on its own held-out samples of houses outside the
# evaluation's (scripts/hiermem_stop_threshold.py), each evaluated with it on the same val_unseen move-to
# episodes. Two runs at a time, one core each. Prints the markdown table at the end
# (scripts/hiermem_ablation_table.py). Without the calibrated stop, at this budget the argmax policies
# pass the goal and walk on (hm: 0 of 78 episodes stopped; docs/hiermem_runs.md).
#
#   scripts/hiermem_ablations.sh OUT EPISODES [STEPS] [DATA] [EXCLUDE]
#
# OUT       a new directory for the runs
# EPISODES  an episodes file, e.g. from `navmem episodes --houses 0:100 --per-house 10 --seed 0
#           --split val_unseen --segments 1 --out E/a1` (200 episodes; the README's A.1 set)
# STEPS     optimiser steps per run (default 4500: at 1200 the policies had not learned to stop, SR 0)
# DATA      a hiermem-cpu RUN/data cache to share (default: each run generates its own; the
#           no-cross-validation run always generates its own)
# EXCLUDE   the evaluation's houses, left out of the stop calibration (default 0:100, the A.1 set's)
set -u
out=$1; episodes=$(realpath "$2"); steps=${3:-4500}; data=${4:-}; exclude=${5:-0:100}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"; cd "$out"
export OMP_NUM_THREADS=1
one() {
  name=$1; shift
  [ -f "$name/eval_a1/metrics.json" ] && return 0
  local with=()
  [ -n "$data" ] && with=(--data "$data")
  for a in "$@"; do [[ $a == data.cross_validate=false ]] && with=(); done
  navmem train hiermem-cpu --out "$name" "${with[@]}" --set train.steps="$steps" --set data.eval_per_house=0 \
    "$@" > "$name.train.log" 2>&1 || return 1
  local source=$name/data; [ ${#with[@]} -gt 0 ] && source=$data  # what the run trained on
  python "$here/hiermem_stop_threshold.py" "$name/checkpoints/latest" "$source" --exclude-houses "$exclude" \
    > "$name.stop.log" 2>&1 || return 1
  threshold=$(tail -1 "$name.stop.log" | python -c "import json, sys; print(json.load(sys.stdin)['stop_threshold'])")
  navmem eval --agent hiermem --checkpoint "$name/checkpoints/latest" --set stop_threshold="$threshold" \
    --episodes "$episodes" --out "$name/eval_a1" --workers 1 > "$name.eval.log" 2>&1
  echo "$name: $(tail -1 "$name.eval.log")"
}
( one hm_tse; one no_memory --set policy.window=0 --set policy.long_term=0
  one wm_2_16 --set policy.window=2 --set policy.long_term=16; one no_cv --set data.cross_validate=false ) &
( one hm --set policy.temporal_embedding=false --set policy.segment_embedding=false
  one short_only --set policy.long_term=0; one no_agg --set policy.aggregator=none ) &
wait
python "$here/hiermem_ablation_table.py" .
