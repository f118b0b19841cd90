"""Keep transformers' own progress bars and chatter out of votabench's output, for one block of code.

``with quiet_transformers(): ...`` turns off the ``Loading weights`` / ``Writing model shards`` bars (and
the hub's download bars) and lowers transformers' log level to errors, then restores exactly what was set
before, so code that uses transformers outside votabench's commands sees its own settings unchanged.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_transformers(downloads: bool = False) -> Iterator[None]:
    """Silence transformers inside the block. ``downloads=True`` keeps the hub's download bars (a user who
    asked for a download wants to see it progress)."""
    from huggingface_hub.utils.tqdm import (
        are_progress_bars_disabled,
        disable_progress_bars,
        enable_progress_bars,
    )
    from transformers.utils import logging as tlog

    bars, level = tlog.is_progress_bar_enabled(), tlog.get_verbosity()
    hub_bars_off = are_progress_bars_disabled()
    tlog.disable_progress_bar()  # type: ignore[no-untyped-call]  # unannotated; also turns the hub's bars off
    if downloads and not hub_bars_off:
        enable_progress_bars()
    tlog.set_verbosity(logging.ERROR)  # what set_verbosity_error() does (unannotated)
    try:
        yield
    finally:
        tlog.set_verbosity(level)
        if bars:
            tlog.enable_progress_bar()  # type: ignore[no-untyped-call]  # unannotated in transformers
        if hub_bars_off:
            disable_progress_bars()
        else:
            enable_progress_bars()
