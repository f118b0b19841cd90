"""votabench: VoTa-Bench (ALFRED embodied task planning) as a fast, installable benchmark.

The core package imports no ML framework; heavy parts live in plugins behind extras.
"""

from __future__ import annotations

from votabench._version import __version__
from votabench.loop.env import register_envs

__all__ = ["__version__"]

# Registration is cheap (ids and entry points only); the env's backend loads on gymnasium.make.
register_envs()
