"""Scoring: numbers from run records.

* :mod:`~votabench.scoring.metrics`: SR and PL per task type, in the paper's layout (``summary.json``);
* :mod:`~votabench.scoring.compare`: paired bootstrap, McNemar and Wilson intervals (``votabench compare``);
* :mod:`~votabench.scoring.analysis`: the error taxonomy of failed episodes;
* :mod:`~votabench.scoring.results`: run directories as pandas DataFrames (the ``analysis`` extra).

Nothing is imported here, so importing one of them does not import the others.
"""
