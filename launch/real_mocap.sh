#!/usr/bin/env bash
# The quickstart's stages on real mocap: BVH folders (default: both Bandai Namco sets in
# ../shared/data/bvh; Bandai or Mixamo rigs, with Bandai labels or <take>.txt captions) -> shards with a held-out split by performance (every take of a content x
# style pair on one side) -> tokenizer -> tokens -> pre-training -> instruction tuning ->
# evaluator -> bundle -> mgpt-eval (paper protocol) on the held-out split -> report with GIFs.
#
#   bash launch/real_mocap.sh [BVH folder ...]        # tiny models, CPU
#   SIZE=smoke bash launch/real_mocap.sh              # a few steps per stage (the slow test)
#
# Every size can also be set on its own from the environment (VQ_STEPS=..., as in quickstart.sh),
# the seed of the training stages (SEED, 0 by default; the held-out split does not change with it),
# the overrides of the tokenizer stage (VQ_ARGS) and of both LM stages (LM_ARGS), more options of
# build_token_shards (TOKEN_ARGS), and the group key of the held-out split (SPLIT_GROUP, below).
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
# 4,000 tokenizer steps leave the LM more (reconstructions at 95 % of the Real row's t2m R@3 on
# test against 90 %) but gave the same t2m share in three runs, for 3 to 4 more minutes (round 9).
VQ_STEPS=${VQ_STEPS:-2000}
# Sizes for real motion, each setting measured on the val split (docs/real-mocap.md). The tiny LM
# needs longer schedules than the quickstart's to learn the motion vocabulary from 310 clips, and
# its text-to-motion is bound by its step budget (on val, 1,600 + 3,600 steps: t2m R@3 76 % of
# the Real row; twice that: 83 %). The LM stages batch their examples by length (the stages'
# data.length_pool_batches), which makes their steps about 1.4x cheaper here, so this budget
# now buys 2,400 + 5,600 steps: 82 % of Real on val, in the LM time 1,600 + 3,600 took before.
# In that time a 3.4x wider LM, other learning rates or weight decays, task weights or another split
# of the steps between the stages did no better on val (53 to 83 % of Real against 82 %;
# docs/real-mocap.md, round 7).
PRETRAIN_STEPS=${PRETRAIN_STEPS:-2400}
INSTRUCT_STEPS=${INSTRUCT_STEPS:-5600}
EVALUATOR_STEPS=${EVALUATOR_STEPS:-800}
REPLICATIONS=${REPLICATIONS:-3}
# Tokenizer settings for real motion: the tiny preset's 128 codes and a heading term. The heading
# is the running sum of the root's angular velocity, one feature of 263, so its errors turn every
# later pose of a take; weight 0.3 beat 1.0, which took accuracy from the poses (PA-MPJPE). 512
# codes reconstruct better (val MPJPE 43.5 against 48.8 mm at 2,000 steps) but the tiny LM does
# not learn four times the vocabulary from the same clips: with the long LM schedule above, t2m
# R@3 on val stayed at 0.297 (44 % of Real) with 512 codes against 0.443 (65 %) with 128.
# Codes of 16 or 8 dimensions (model.vq.code_dim, 64 here) reconstruct 1 mm better on val, and t2m
# R@3 falls from 82 to 76 and 67 % of Real: the LM writes their strings worse. FSQ or residual VQ
# of 128 codes and 2 frames per code reconstruct no better; even 32,768 FSQ codes stay above 40 mm
# held out (docs/real-mocap.md, round 8).
VQ_ARGS=${VQ_ARGS:-model.vq.codebook_size=128 model.vq.w_heading=0.3}
# The tiny LM memorises the train clips' code strings (its t2m loss falls far below the val clips').
# Two remedies, chosen on val: each train motion also tokenised from frames 1, 2 and 3 (three
# shifted copies: other code strings of the same motions), and dropout 0.1 on the LM's hidden states
# but not on its attention probabilities, which on CPU cost most of dropout's time (the LM stages
# 1.6x slower with both, 1.3x with the hidden-state dropout alone). Together they gave the lowest
# val losses (t2m 2.05 nats per code; 2.32 with the dropout alone, 2.53 with the copies alone) and
# t2m R@3 0.516 on val (76 % of Real; 0.443 without either).
TOKEN_ARGS=${TOKEN_ARGS:---shifted-copies 3}
LM_ARGS=${LM_ARGS:-model.lm.dropout_rate=0.1 model.lm.attention_dropout_rate=0.0}
SPLIT_RATIOS=${SPLIT_RATIOS:-0.8,0.1,0.1}   # train,val,test shares of the performances
# The performance in a Bandai file name: the name without its set prefix and take number
# (dataset-1_walk_active_001 and dataset-2_walk_active_002 -> walk_active), so a content x style
# pair recorded in both sets is on one side. Takes named otherwise are each their own group, and
# the shard build says so in a warning: give your own folders' pattern here.
SPLIT_GROUP=${SPLIT_GROUP:-'dataset-[0-9]+_(.+)_[0-9]+'}
# The held-out split holds 112 motions (56 takes and their mirrors): R-Precision in groups of
# 32 as the paper, fewer Diversity / MultiModality draws than its 300 / 100.
EVAL_SIZES=${EVAL_SIZES:---diversity-pairs 50 --mm-captions 10 --mm-generations 10 --mm-pairs 5}
REPORT_SIZES=${REPORT_SIZES:---gifs 4 --prompts 4}
# shellcheck source=launch/tiny_stages.sh
source "$(dirname "$0")/tiny_stages.sh"

SOURCES=()
for folder in "$@"; do SOURCES+=(--source "bvh:$folder"); done

echo "== 1/9 motion shards from $# BVH folder(s), held out by performance"
# Takes shorter than 24 frames (1.2 s, KIT-ML's minimum) are quarantined; 40 would reject 7 % of
# Bandai's; long takes are cut into 9.6 s windows; SPLIT_GROUP (above) groups the takes.
python -m data_pipelines.build_motion_shards "${SOURCES[@]}" --out "$OUT/shards" --overwrite --mirror \
  --min-frames 24 --split-ratios "$SPLIT_RATIOS" --split-group "$SPLIT_GROUP" --seed 0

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
