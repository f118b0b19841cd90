"""Keep transformers' own progress bars and chatter out of votabench's output, for one block of code.

``with quiet_transformers(): ...`` turns off the ``Loading weights`` / ``Writing model shards`` bars (and
the hub's download bars) and lowers transformers' log level to errors, then restores exactly what was set
before, so code that uses transformers outside votabench's commands sees its own settings unchanged.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_transformers(downloads: bool = False) -> Iterator[None]:
    """Silence transformers inside the block. ``downloads=True`` keeps the hub's download bars (a user who
    asked for a download wants to see it progress)."""
    import huggingface_hub.utils as hub
    from transformers.utils import logging as tlog

    bars, level = tlog.is_progress_bar_enabled(), tlog.get_verbosity()
    hub_bars_off = hub.are_progress_bars_disabled()
    tlog.disable_progress_bar()  # also turns the hub's bars off
    if downloads and not hub_bars_off:
        hub.enable_progress_bars()
    tlog.set_verbosity_error()
    try:
        yield
    finally:
        tlog.set_verbosity(level)
        if bars:
            tlog.enable_progress_bar()
        if hub_bars_off:
            hub.disable_progress_bars()
        else:
            hub.enable_progress_bars()
