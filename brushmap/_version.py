"""The package version (a leaf module: what a file or a log records as ``brushmap_version``)."""

__version__ = "0.1.0"
