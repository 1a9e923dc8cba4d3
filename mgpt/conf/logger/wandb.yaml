# Weights & Biases: online with an API key and network, otherwise an offline run for `wandb sync`.
# WANDB_DIR, WANDB_PROJECT and WANDB_ENTITY are respected; logger.group names a sweep's group.
kind: wandb
