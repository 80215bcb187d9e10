"""The one source of ctjax's version (``pyproject.toml`` reads it; ``ctjax --version`` prints it)."""

__version__ = "0.2.0"
