"""The evaluation protocol: generators, repeated replications, metrics and report tables."""
