"""The run a report is about, read through :mod:`votabench.runs.rundir` (the one reader of run
directories)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from votabench.errors import VotabenchError
from votabench.runs import rundir
from votabench.runs.records import EpisodeRecord


class ReportError(VotabenchError):
    """The run directory cannot be reported on (missing, unreadable); the message says why."""


@dataclass
class Run:
    path: Path
    manifest: dict[str, Any]  # as written, not validated: a report only shows what it says
    records: list[EpisodeRecord]
    bad_lines: list[int] = field(default_factory=list)  # 1-based numbers of lines that are not records
    outside: list[str] = field(default_factory=list)  # recorded ids that are not in the run's selection

    def setting(self, name: str, default: Any = None) -> Any:
        """A setting of the run as its manifest records it (in ``config``), else ``default``."""
        return settings_of(self.manifest).get(name, default)

    @property
    def n_selected(self) -> int | None:
        """How many episodes the run set out to do (None when the manifest does not say)."""
        ids = self.manifest.get("episode_ids")
        return len(ids) if isinstance(ids, list) else None

    @property
    def partial(self) -> bool:
        """The run recorded fewer episodes than it selected (interrupted, or still running)."""
        n = self.n_selected
        return n is not None and len(self.records) < n


def settings_of(manifest: dict[str, Any]) -> dict[str, Any]:
    """The run's settings in a manifest as :func:`votabench.runs.rundir.read_manifest_data` gives it."""
    config = manifest.get("config")
    return config if isinstance(config, dict) else {}


def load_run(run_dir: Path) -> Run:
    """Read a run directory with :func:`votabench.runs.rundir.read_episodes` in its lenient mode: damaged or
    torn lines of ``episodes.jsonl`` are skipped and listed, a repeated id counts once (the last record),
    old record versions are migrated; records of episodes the manifest did not select are set aside."""
    run_dir = Path(run_dir)
    try:
        found, problems = rundir.read_episodes(run_dir, strict=False)
        manifest = rundir.read_manifest_data(run_dir)
    except rundir.RunDirError as e:
        raise ReportError(str(e)) from None
    bad = [p.line for p in problems if p.kind in ("torn_tail", "corrupt", "invalid") and p.line is not None]
    selected = manifest.get("episode_ids")
    keep = set(selected) if isinstance(selected, list) else None
    records = [r for r in found if keep is None or r.episode_id in keep]
    outside = [r.episode_id for r in found if keep is not None and r.episode_id not in keep]
    return Run(run_dir, manifest, records, bad, outside)


def partial_note(run: Run) -> str:
    return (
        f"{len(run.records)} of {run.n_selected} selected episodes are recorded, and the "
        f"scores cover only those (finish it with `votabench eval ... --resume --out {run.path}`)"
    )
