"""The text-motion evaluator of Guo et al.: its network, word features, caption taggers and checkpoints."""
