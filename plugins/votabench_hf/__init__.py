"""Local transformers models as votabench policies and judges (extra ``[hf]``).

Nothing heavy is imported here: torch and transformers load when a model is built or loaded.
"""

# What `votabench list` checks (without importing) before it calls this plugin's entries available.
REQUIRES = ("torch", "transformers")
EXTRA = "hf"
