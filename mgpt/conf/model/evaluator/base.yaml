# The official Guo et al. sizes (the EvaluatorConfig defaults).
preset: base
