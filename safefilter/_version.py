"""The library's version (one place: the package, the dataset and model metadata read it)."""

__version__ = "0.1.0"
