"""Exceptions with messages a user can act on."""

from __future__ import annotations


class VotabenchError(Exception):
    """Base class of the errors votabench raises on purpose."""


class DataNotFoundError(VotabenchError):
    """The upstream data is not downloaded or built; the message says which command to run."""


class DataIntegrityError(VotabenchError):
    """A data file is corrupt, truncated, malformed or has the wrong hash; the message names it."""


class UnknownEpisodeError(VotabenchError, KeyError):
    """An episode id that is not in the split."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class OptionError(VotabenchError, ValueError):
    """A bad option or argument value (an unknown split, a negative timeout); the message names the
    accepted values."""
