"""brushmap: cancer-cell mapping from the mechanics of the cellular brush."""

__version__ = "0.1.0"
