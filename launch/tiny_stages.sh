# Stages 2-7 of the pipeline at tiny size, shared by quickstart.sh and real_mocap.sh (sourced, not
# run): tokenizer, token shards, LM pre-training, instruction tuning, evaluator and bundle, from the
# motion shards in $OUT/shards. Reads OUT, VQ_STEPS, PRETRAIN_STEPS, INSTRUCT_STEPS,
# EVALUATOR_STEPS, PROGRESS, SEED (the training stages' seed; 0 by default), VQ_ARGS (more
# overrides of the tokenizer stage, a list of key=value words; empty by default), TOKEN_ARGS (more
# options of build_token_shards; empty by default) and LM_ARGS (the overrides of both LM stages, in
# place of the default below) from the calling script. Sourcing it also sets the scripts' threads.

# Two threads per process unless OMP_NUM_THREADS says otherwise (one on a one-core machine): the
# stages run one after another, and on 2 cores the real-mocap instruction stage ran 300 steps in
# 65 s against 90 s with one thread (start-up included), the tokenizer's step 1.3x faster.
cores=$(nproc 2>/dev/null || echo 1)
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-$((cores < 2 ? cores : 2))}

train_tiny_stages() {
  local train="mgpt-train experiment=quickstart seed=${SEED:-0} trainer.enable_progress_bar=${PROGRESS:-true}"
  # A tiny LM on a thousand procedural motions underfits long before it overfits: no dropout.
  local lm_args=${LM_ARGS:-model.lm.dropout_rate=0.0}

  echo "== 2/9 motion tokenizer (VQ-VAE)"
  # shellcheck disable=SC2086  # VQ_ARGS is a list of overrides
  $train stage=vqvae data.shards="$OUT/shards" data.batch_size=64 optim.lr=2e-3 \
    trainer.max_steps="$VQ_STEPS" trainer.val_every_steps="$VQ_STEPS" hydra.run.dir="$OUT/vqvae" ${VQ_ARGS:-}

  echo "== 3/9 token shards"
  # shellcheck disable=SC2086  # TOKEN_ARGS is a list of options
  python -m data_pipelines.build_token_shards --motion-shards "$OUT/shards" --tokenizer "$OUT/vqvae" --out "$OUT/tokens" \
    --overwrite ${TOKEN_ARGS:-}

  echo "== 4/9 LM pre-training (span corruption + translation)"
  # shellcheck disable=SC2086  # LM_ARGS is a list of overrides
  $train stage=pretrain data.shards="$OUT/tokens" data.batch_size=32 optim.lr=3e-3 $lm_args \
    trainer.max_steps="$PRETRAIN_STEPS" trainer.val_every_steps="$PRETRAIN_STEPS" hydra.run.dir="$OUT/pretrain"

  echo "== 5/9 instruction tuning"
  # shellcheck disable=SC2086
  $train stage=instruct init_from="$OUT/pretrain" tokenizer_ckpt="$OUT/vqvae" data.shards="$OUT/tokens" \
    data.batch_size=32 optim.lr=3e-3 $lm_args trainer.max_steps="$INSTRUCT_STEPS" \
    trainer.val_every_steps="$INSTRUCT_STEPS" hydra.run.dir="$OUT/instruct"

  # Captions without word/POS tokens (BVH labels) are tagged by the package's default tagger.
  echo "== 6/9 text-motion evaluator"
  $train stage=evaluator data.shards="$OUT/shards" data.batch_size=32 optim.lr=1e-3 \
    trainer.max_steps="$EVALUATOR_STEPS" trainer.val_every_steps="$EVALUATOR_STEPS" hydra.run.dir="$OUT/evaluator"

  echo "== 7/9 export the inference bundle"
  mgpt export "$OUT/instruct" --vq "$OUT/vqvae" -o "$OUT/bundle" --force
}
