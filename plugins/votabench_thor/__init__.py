"""votabench's AI2-THOR backend (extra ``[thor]``: ``ai2thor==2.1.0``), registered as ``ai2thor``.

Modules: :mod:`~votabench_thor.traj` (ALFRED's traj_data), :mod:`~votabench_thor.controller` (the
controller session, scene restore, sticky sets), :mod:`~votabench_thor.skills` (the reference's eight
skills), :mod:`~votabench_thor.goals` (the core goal algebra over THOR metadata) and
:mod:`~votabench_thor.backend` (the Backend protocol). Importing it does not import ``ai2thor``.
"""

from votabench_thor.backend import AI2ThorBackend
from votabench_thor.traj import ALFRED_DATA_ENV, AI2ThorUnavailableError, load_traj_data, traj_data_path

# What `votabench list` checks (without importing) before it calls this plugin's backend available.
REQUIRES = ("ai2thor",)
EXTRA = "thor"

__all__ = ["ALFRED_DATA_ENV", "AI2ThorBackend", "AI2ThorUnavailableError", "load_traj_data", "traj_data_path"]
