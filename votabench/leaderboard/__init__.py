"""The leaderboard: build submissions from runs, validate and re-execute them, render the table and page.

* :mod:`votabench.leaderboard.submission` — the submission: one JSON file per row, versioned and
  schema-checked, data only (``leaderboard/schema/``).
* :mod:`votabench.leaderboard.checks` — consistency of a submission's numbers (no data or simulator needed
  except for the episode-id checks).
* :mod:`votabench.leaderboard.submit` — a submission from one or more run directories.
* :mod:`votabench.leaderboard.verify` — re-execute the recorded planner outputs through
  :class:`votabench.loop.session.EpisodeSession` on the symbolic backend and recompute SR/PL.
* :mod:`votabench.leaderboard.build` — ``leaderboard/README.md`` and the static ``index.html``.
"""
