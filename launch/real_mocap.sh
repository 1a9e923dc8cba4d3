#!/usr/bin/env bash
# The quickstart's stages on real mocap: BVH folders (default: both Bandai Namco sets in
# ../shared/data/bvh) -> shards with a held-out split by performance (every take of a content x
# style pair on one side) -> tokenizer -> tokens -> pre-training -> instruction tuning ->
# evaluator -> bundle -> mgpt-eval (paper protocol) on the held-out split -> report with GIFs.
#
#   bash launch/real_mocap.sh [BVH folder ...]        # tiny models, CPU
#   SIZE=smoke bash launch/real_mocap.sh              # a few steps per stage (the slow test)
#
# Every size can also be set on its own from the environment (VQ_STEPS=..., as in quickstart.sh).
set -euo pipefail
OUT=${OUT:-runs/real_mocap}
if [ "$#" -eq 0 ]; then
  SHARED=${MGPT_SHARED_DATA:-../shared/data}
  for set in bandai_dataset1 bandai_dataset2_part; do
    [ -d "$SHARED/bvh/$set" ] && set -- "$@" "$SHARED/bvh/$set"
  done
  [ "$#" -gt 0 ] || { echo "real_mocap.sh: no BVH folder given and none found in $SHARED/bvh" >&2; exit 2; }
fi
if [ "${SIZE:-full}" = smoke ]; then
  : "${VQ_STEPS:=20}" "${PRETRAIN_STEPS:=20}" "${INSTRUCT_STEPS:=20}" "${EVALUATOR_STEPS:=20}" "${REPLICATIONS:=1}"
  : "${EVAL_SIZES:=--group-size 8 --diversity-pairs 8 --mm-captions 2 --mm-generations 3 --mm-pairs 2}"
  : "${REPORT_SIZES:=--gifs 1 --prompts 1 --captions 6}"
fi
VQ_STEPS=${VQ_STEPS:-2000}
PRETRAIN_STEPS=${PRETRAIN_STEPS:-800}
INSTRUCT_STEPS=${INSTRUCT_STEPS:-1200}
EVALUATOR_STEPS=${EVALUATOR_STEPS:-800}
REPLICATIONS=${REPLICATIONS:-3}
# Tokenizer settings for real motion (README, "Real mocap end to end": held-out MPJPE of each at
# 1,000 steps). 512 codes instead of the tiny preset's 128: the held-out performances need more
# poses than 128 codes place. The heading term: the root's angular velocity is one feature of 263,
# but its running sum turns every later pose of a take, and its errors made 9 mm of 56; weight 0.3
# beat 1.0, which took accuracy from the poses (PA-MPJPE). The price of 512 codes: a lower t2m
# R@3 of the tiny LM, which has four times the motion vocabulary to learn from the same clips.
VQ_ARGS=${VQ_ARGS:-model.vq.codebook_size=512 model.vq.w_heading=0.3}
SPLIT_RATIOS=${SPLIT_RATIOS:-0.8,0.1,0.1}   # train,val,test shares of the performances
# The held-out split holds about 60 clips (30 takes and their mirrors): R-Precision in groups of
# 32 as the paper, fewer Diversity / MultiModality draws than its 300 / 100.
EVAL_SIZES=${EVAL_SIZES:---diversity-pairs 50 --mm-captions 10 --mm-generations 10 --mm-pairs 5}
REPORT_SIZES=${REPORT_SIZES:---gifs 4 --prompts 4}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
# shellcheck source=launch/tiny_stages.sh
source "$(dirname "$0")/tiny_stages.sh"

SOURCES=()
for folder in "$@"; do SOURCES+=(--source "bvh:$folder"); done

echo "== 1/9 motion shards from $# BVH folder(s), held out by performance"
# Takes shorter than 24 frames (1.2 s, KIT-ML's minimum) are quarantined; 40 would reject 7 % of
# Bandai's; long takes are cut into 9.6 s windows. Group key: the performance, the file name
# without its set prefix and take number (dataset-1_walk_active_001 and dataset-2_walk_active_002
# -> walk_active), so a content x style pair recorded in both sets is on one side.
python -m data_pipelines.build_motion_shards "${SOURCES[@]}" --out "$OUT/shards" --overwrite --mirror \
  --min-frames 24 --split-ratios "$SPLIT_RATIOS" --split-group 'dataset-[0-9]+_(.+)_[0-9]+' --seed 0

train_tiny_stages

echo "== 8/9 evaluation on the held-out split (paper protocol)"
# shellcheck disable=SC2086  # EVAL_SIZES is a list of options
mgpt-eval --shards "$OUT/shards" --evaluator "$OUT/evaluator" --bundle "$OUT/bundle" --tokenizer "$OUT/vqvae" \
  --protocol paper --split test --replications "$REPLICATIONS" $EVAL_SIZES --no-progress --out "$OUT/eval"

echo "== 9/9 report (tables, GIFs of held-out clips and generated motions, captions)"
# shellcheck disable=SC2086
python launch/real_mocap_report.py --bundle "$OUT/bundle" --shards "$OUT/shards" --tables "$OUT/eval/tables.md" \
  $REPORT_SIZES --out "$OUT/report"
echo "done: $OUT/report/README.md"
