#!/usr/bin/env bash
# Tokenizer kind x vocabulary sweep (ema | fsq | rvq at 512 and ~1,024 codes) on one shard set:
# the Hydra multirun (tiny architecture, one CPU process per run, one run after another), the
# codes each tokenizer uses over the whole training split, with EVALUATOR set (a stage=evaluator
# run trained on the same shards) the FID of each tokenizer's reconstructions of the val split,
# then the sweep report.
#   [EVALUATOR=runs/evaluator] [CODES=ema-512,fsq-512] launch/quantizer_sweep.sh SHARDS OUT [overrides...]
# e.g. launch/quantizer_sweep.sh data/bandai/shards runs/sweeps/quantizers trainer.max_steps=300
# (data/bandai/shards: the shard set of launch/real_mocap.sh, built as in docs/tokenizers.md)
# (later overrides win over the defaults below; CODES picks the mgpt/conf/model/codes presets).
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: [EVALUATOR=DIR] $0 SHARDS OUT [overrides...]" >&2
  exit 2
fi
SHARDS=$1 OUT=$2
shift 2
TRAIN=${TRAIN:-mgpt-train}
CODES=${CODES:-ema-512,fsq-512,rvq-512,ema-1024,fsq-1024,rvq-1024}
# Diversity pairs: the val split of a small set holds fewer motions than the paper's 300.
EVAL_ARGS=${EVAL_ARGS:---split val --replications 1 --diversity-pairs 60}
$TRAIN --multirun stage=vqvae model/vq=tiny \
  model/codes="$CODES" \
  data.shards="$SHARDS" data.batch_size=32 data.num_workers=0 optim.lr=1e-3 optim.warmup_steps=50 \
  trainer.max_steps=1000 trainer.val_every_steps=500 trainer.log_every_steps=100 \
  trainer.checkpoint_every_steps=1000 trainer.keep_last_checkpoints=1 trainer.enable_progress_bar=false \
  hydra.sweep.dir="$OUT" "$@"
python -m data_pipelines.sweep_code_usage "$OUT" --shards "$SHARDS"
if [ -n "${EVALUATOR:-}" ]; then
  for run in "$OUT"/*/; do
    [ -f "$run/run.json" ] || continue
    # shellcheck disable=SC2086  # EVAL_ARGS is a list of options
    mgpt-eval --shards "$SHARDS" --evaluator "$EVALUATOR" --tokenizer "$run" --tasks reconstruction \
      $EVAL_ARGS --no-progress --out "$run/eval"
  done
fi
python -m data_pipelines.sweep_report "$OUT"
