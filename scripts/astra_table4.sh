#!/usr/bin/env bash
# Issue 10 item 6: seed 000's Table 4 in shape for astra-cpu: compression 4x / 16x / 64x x memory 50 / 100
# frames, each trained with the same budget on the same data, each evaluated on the same lifelong
# episodes with the map planner, memory kept and memory cleared at every sub-task (the revisit SPL
# pair), 500 steps a sub-task as the lifelong baselines. Two runs at a time, one core each. Prints the
# table at the end (scripts/astra_table4.py). Cost here: the vlm agent plays about 6 steps a second on
# one core, so a 7-sub-task episode that finds nothing takes about 10 minutes; size EPISODES to fit.
#
#   scripts/astra_table4.sh OUT EPISODES DATA [MINUTES]
#
# OUT       a new directory for the runs
# EPISODES  lifelong episodes at 400x352, e.g. `navmem episodes --task lifelong --houses 0:500 --per-house 2
#           --split val_unseen --size 352 --out E/ll` (sizes other than the recipe's are resized)
# DATA      an astra-cpu RUN/data directory to share (frontier/ and lifelong/ at 400x352)
# MINUTES   training budget per run (default 30)
set -u
out=$1; episodes=$(realpath "$2"); data=$(realpath "$3"); minutes=${4:-30}
mkdir -p "$out"; cd "$out"
export OMP_NUM_THREADS=1
one() {
  name=$1; rate=$2; memory=$3
  if [ ! -f "$name/checkpoints/latest/checkpoint.json" ]; then
    navmem train astra-cpu --out "$name" --data "$data" --minutes "$minutes" --set policy.rate="$rate" \
      --set data.memory="$memory" --set data.eval_per_house=0 > "$name.train.log" 2>&1 || return 1
  fi
  for clear in false true; do
    navmem eval --agent vlm --checkpoint "$name/checkpoints/latest" --set planner=map \
      --set clear_memory_per_subgoal=$clear --set max_frames="$memory" --size 352 --height 400 \
      --episodes "$episodes" --out "$name/eval_clear_$clear" --workers 1 --max-steps 5000 --max-steps-per-subgoal 500 > "$name.eval_$clear.log" 2>&1
  done
  echo "$name: $(tail -1 "$name.eval_false.log")"
}
( one r4_m50 4 50; one r16_m100 16 100; one r64_m50 64 50 ) &
( one r16_m50 16 50; one r4_m100 4 100; one r64_m100 64 100 ) &
wait
python "$(cd "$(dirname "$0")" && pwd)/astra_table4.py" .
