"""The collector's Ray options, checked as ``RunConfig`` checks eval's: a bad value fails before Ray starts.

Unchecked, ``workers=0`` started no actor and the collection ended at once with nothing searched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, TypedDict

from votabench.runs.runspec import ExecutorOptions
from votabench_treesearch.config import SearchConfigError


class RayOptions(TypedDict):
    address: str | None  # None: start a local Ray; "auto" or "host:port": join a cluster
    workers: int  # actors, each with one backend, policy and judge replica
    cpus_per_worker: float
    gpus_per_worker: float
    in_flight: int  # calls queued per actor (back-pressure)


_DEFAULT = ExecutorOptions()  # the defaults eval's executor options have
DEFAULTS = RayOptions(
    address=_DEFAULT.ray_address,
    workers=_DEFAULT.ray_workers,
    cpus_per_worker=_DEFAULT.ray_cpus_per_worker,
    gpus_per_worker=_DEFAULT.ray_gpus_per_worker,
    in_flight=_DEFAULT.ray_in_flight,
)


def ray_options(given: Mapping[str, Any] | None) -> RayOptions:
    """``given`` over the defaults; an unknown name or a value of the wrong kind raises SearchConfigError."""
    unknown = set(given or {}) - set(DEFAULTS)
    if unknown:
        raise SearchConfigError(f"unknown Ray option(s) {sorted(unknown)}; accepted: {', '.join(DEFAULTS)}")
    o = {**DEFAULTS, **(given or {})}

    def count(name: str) -> int:
        v = o[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise SearchConfigError(f"Ray option {name}={v!r} must be an integer >= 1")
        return v

    def share(name: str) -> float:
        v = o[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
            raise SearchConfigError(f"Ray option {name}={v!r} must be a number >= 0 (fractions allowed)")
        return float(v)

    address = o["address"]
    if address is not None and not isinstance(address, str):
        raise SearchConfigError(f"Ray option address={address!r} must be a string or None")
    return RayOptions(
        address=address,
        workers=count("workers"),
        cpus_per_worker=share("cpus_per_worker"),
        gpus_per_worker=share("gpus_per_worker"),
        in_flight=count("in_flight"),
    )
