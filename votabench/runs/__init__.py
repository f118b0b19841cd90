"""Runs: what a run writes and reads back.

* :mod:`~votabench.runs.records`: the versioned run records (``RunManifest``, ``EpisodeRecord``,
  ``StepRecord``) with their JSON Schemas;
* :mod:`~votabench.runs.rundir`: the one reader of a run directory, with one policy for damaged lines;
* :mod:`~votabench.runs.rundir_lock`: one writer per output directory (``DIR/.lock``);
* :mod:`~votabench.runs.redact`: credentials never reach a file;
* :mod:`~votabench.runs.training_data`: the training-data rows the collector writes and the trainer reads.

Nothing is imported here, so importing one of them does not import the others.
"""
