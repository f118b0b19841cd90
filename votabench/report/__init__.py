"""``votabench report``: a markdown report with plots for one run directory (or several, compared).

Reads the run directory through :mod:`votabench.runs.rundir` (a torn last line from a killed run, or a line
that is not an episode record, is skipped and listed, never fatal), recomputes the metrics and the error
analysis from the records, and writes:

* ``report.md``: the SR/PL table in the paper's layout, counts, end reasons, the error table, the most
  common error reasons, and the worst and a typical failure with their steps (:mod:`.markdown`);
* ``sr_pl.png``: SR and PL per task type; ``step_outcomes.png``: per step index, how many outputs
  succeeded, failed, were invalid or ``done``; ``errors.png`` (:mod:`.plots`);
* ``trajectories/<episode>.png``: a strip of the rendered observation after every step, made by
  re-executing the recorded steps on the symbolic backend (same episode, seed and rules) through the
  session (:mod:`.trajectories`, :func:`votabench.loop.replay.replay`).

matplotlib comes with the ``plots`` extra and is imported only in :mod:`.plots`, lazily.
"""

from __future__ import annotations

from votabench.report.build import ReportResult, build_comparison, build_report
from votabench.report.markdown import pick_failures
from votabench.report.plots import plot_errors, plot_sr_pl, plot_step_outcomes, step_outcome_counts
from votabench.report.run import ReportError, Run, load_run, partial_note
from votabench.report.trajectories import replay_frames, trajectory_strip

__all__ = [
    "ReportError",
    "ReportResult",
    "Run",
    "build_comparison",
    "build_report",
    "load_run",
    "partial_note",
    "pick_failures",
    "plot_errors",
    "plot_sr_pl",
    "plot_step_outcomes",
    "replay_frames",
    "step_outcome_counts",
    "trajectory_strip",
]
