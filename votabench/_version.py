"""The package version, in a module of its own: any module may import it without importing the package
root (whose import registers the gymnasium envs). pyproject.toml reads it from here."""

__version__ = "0.1.0"
