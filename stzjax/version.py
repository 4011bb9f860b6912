"""The package version, in one place (stzjax.__version__ and dataset metadata read it)."""

__version__ = "0.1.0"

__all__ = ["__version__"]
