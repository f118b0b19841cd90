"""The executor options that ``eval`` and ``collect`` share (one spelling, one help text)."""

from __future__ import annotations

from typing import Annotated

import typer

Executor = Annotated[
    str, typer.Option(help="local (this process, or --workers processes) | ray (actors on a Ray cluster).")
]
RayAddress = Annotated[
    str | None,
    typer.Option(help="Ray cluster to join (auto, host:port, ray://...); default: start a local Ray."),
]
RayWorkers = Annotated[
    int, typer.Option(min=1, help="Ray actors, each with one backend and one policy (and judge) replica.")
]
RayCpus = Annotated[float, typer.Option(min=0, help="CPUs per Ray actor (fractions allowed).")]
RayGpus = Annotated[
    float, typer.Option(min=0, help="GPUs per Ray actor (fractions allowed, e.g. 0.5: two per GPU).")
]
