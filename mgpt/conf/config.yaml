# Root of the Hydra config. Defaults come from the typed dataclasses (mgpt/train/config.py);
# every file under mgpt/conf/ only changes values. Merge order: dataclasses -> groups below in this
# order -> recipe (the paper's per-size presets, mgpt/conf/recipe/) -> experiment -> command line.
defaults:
  - base_config
  - stage: vqvae
  - model/vq: tiny
  # Quantizer kind and vocabulary (mgpt/conf/model/codes/), on top of the architecture; none = the
  # architecture preset's own EMA codebook.
  - optional model/codes: null
  - model/lm: tiny
  - model/evaluator: tiny
  - data: procedural
  - trainer: cpu
  - logger: csv
  - _self_
  - optional recipe: null
  - optional experiment: null

hydra:
  run:
    dir: runs/${stage}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/sweeps/${stage}/${now:%Y-%m-%d_%H-%M-%S}
    # The job number only: override_dirname holds '/' for group overrides (model/vq=tiny makes
    # nested folders) and passes the 255-byte file-name limit with a few overrides. Each run's
    # overrides stay in <run>/.hydra/overrides.yaml (the sweep report shows the swept ones).
    subdir: ${hydra:job.num}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [trainer.max_steps, data.shards]
