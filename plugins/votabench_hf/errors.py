"""The hf plugin's errors, in a leaf module: the engine and the GGUF conversion both raise them, and the
conversion is imported by the engine (a shared error must not make the two import each other)."""

from __future__ import annotations

from votabench.errors import VotabenchError


class ModelLoadError(VotabenchError, RuntimeError):
    """The checkpoint cannot be loaded as asked (wrong path, no fit, bad option)."""
