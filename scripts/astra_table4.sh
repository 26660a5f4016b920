#!/usr/bin/env bash
# Issue 10 item 6: seed 000's Table 4 in shape for astra-cpu: compression 4x / 16x / 64x x memory 50 / 100
# frames, each trained with the same step budget on the same data (the seed trains every cell alike; a
# step budget, not minutes, so a cell's share of the machine does not change what it learns), each
# evaluated on the same lifelong episodes with the map planner, with the memory kept and, for the cells
# in CLEARED, cleared at every sub-task (the revisit SPL pair). Two runs at a time, one core each.
# Resumable: a finished training or evaluation is kept. Prints the table at the end
# (scripts/astra_table4.py). Cost here: the vlm agent plays 6-10 steps a second on one core, so a
# 7-sub-task episode that finds nothing takes SUBGOAL_STEPS x 7 / 8 seconds; size EPISODES to fit.
#
#   scripts/astra_table4.sh OUT EPISODES DATA [STEPS]
#
# OUT       a new directory for the runs
# EPISODES  lifelong episodes at 352 px, e.g. `navmem episodes --task lifelong --houses 0:500 --per-house 2
#           --subtasks 5:10 --split val_unseen --size 352 --out E/ll` (frames other than the recipe's are resized)
# DATA      an astra-cpu RUN/data directory to share (frontier/ and lifelong/ at 400x352)
# STEPS     training steps per cell (default 900, the recipe's); warm-up is the recipe's share of them (1/9),
#           and the held-out loss is measured at the last step
# env SUBGOAL_STEPS  a sub-task's step budget in the evaluation (default 500, as the lifelong baselines)
# env CLEARED        the cells also evaluated with the memory cleared (default: all six)
set -u
here=$(cd "$(dirname "$0")" && pwd)  # before the cd below: $0 may be relative
out=$1; episodes=$(realpath "$2"); data=$(realpath "$3"); steps=${4:-900}
subgoal_steps=${SUBGOAL_STEPS:-500}
cleared=${CLEARED:-"r4_m50 r4_m100 r16_m50 r16_m100 r64_m50 r64_m100"}
mkdir -p "$out"; cd "$out"
export OMP_NUM_THREADS=1
one() {
  name=$1; rate=$2; memory=$3
  if [ ! -f "$name/checkpoints/latest/checkpoint.json" ]; then
    navmem train astra-cpu --out "$name" --data "$data" --quiet --set train.steps="$steps" \
      --set train.warmup_steps=$(( steps / 9 )) --set train.eval_every="$steps" --set policy.rate="$rate" \
      --set data.memory="$memory" --set data.eval_per_house=0 > "$name.train.log" 2>&1 || return 1
  fi
  for clear in false true; do
    if [ "$clear" = true ] && [[ " $cleared " != *" $name "* ]]; then continue; fi
    navmem eval --agent vlm --checkpoint "$name/checkpoints/latest" --set planner=map \
      --set clear_memory_per_subgoal=$clear --set max_frames="$memory" --size 352 --height 400 \
      --episodes "$episodes" --out "$name/eval_clear_$clear" --workers 1 --max-steps 5000 \
      --max-steps-per-subgoal "$subgoal_steps" > "$name.eval_$clear.log" 2>&1 || return 1
  done
  echo "$name: $(tail -1 "$name.eval_false.log")"
}
( one r4_m100 4 100; one r16_m50 16 50; one r64_m100 64 100 ) &
( one r4_m50 4 50; one r16_m100 16 100; one r64_m50 64 50 ) &
wait
python "$here/astra_table4.py" .
