#!/usr/bin/env bash
# The whole mgpt flow on the built-in procedural dataset, tiny presets, one CPU process per stage:
# the CPU twin of launch/pipeline.sh (same stages, same commands, smaller numbers).
# Every size can be set from the environment, e.g. the smoke test runs it with N=120 ... .
set -euo pipefail
OUT=${OUT:-runs/quickstart}
N=${N:-1000}                    # procedural motions
VQ_STEPS=${VQ_STEPS:-600}
PRETRAIN_STEPS=${PRETRAIN_STEPS:-600}
INSTRUCT_STEPS=${INSTRUCT_STEPS:-1000}
EVALUATOR_STEPS=${EVALUATOR_STEPS:-600}
REPLICATIONS=${REPLICATIONS:-3}
# paper: caption-only text-to-motion prompts, sampled answers cut to the ground-truth length (the
# paper's protocol); length: the true length in the prompt (not comparable with the paper).
PROTOCOL=${PROTOCOL:-paper}
EVAL_SIZES=${EVAL_SIZES:---diversity-pairs 100 --mm-captions 10 --mm-generations 10 --mm-pairs 5}
# shellcheck source=launch/tiny_stages.sh
source "$(dirname "$0")/tiny_stages.sh"

echo "== 1/9 procedural dataset ($N motions) and motion shards"
python -m data_pipelines.build_procedural --out "$OUT/procedural" --num-motions "$N" --seed 0 --overwrite
python -m data_pipelines.build_motion_shards --kind humanml3d --source "$OUT/procedural" --out "$OUT/shards" --overwrite

train_tiny_stages

echo "== 8/9 evaluation (paper-shaped tables, protocol $PROTOCOL)"
# shellcheck disable=SC2086  # EVAL_SIZES is a list of options
mgpt-eval --shards "$OUT/shards" --evaluator "$OUT/evaluator" --bundle "$OUT/bundle" --tokenizer "$OUT/vqvae" \
  --protocol "$PROTOCOL" --replications "$REPLICATIONS" $EVAL_SIZES --out "$OUT/eval"

echo "== 9/9 report (tables, GIFs, captions)"
python launch/make_report.py --bundle "$OUT/bundle" --data "$OUT/procedural" --tables "$OUT/eval/tables.md" --out "$OUT/report"
echo "done: $OUT/report/README.md; try: mgpt generate \"a person waves the right hand\" --model $OUT/bundle -o wave.gif"
