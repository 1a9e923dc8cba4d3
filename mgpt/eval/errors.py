"""The evaluation's input error, apart from the modules that read data (so options can be checked light)."""


class ProtocolInputError(ValueError):
    """The shard set, split or settings cannot be evaluated (too few motions, bad option, ...)."""
