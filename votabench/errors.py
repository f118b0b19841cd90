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


class InfraError(VotabenchError):
    """The infrastructure failed (a server, the network, a worker process), not the policy's own output.

    Policies raise it (or subclasses) for failures a rerun may not meet; the runner records the episode
    as ``error_kind="infra"`` and ``--resume`` runs it again.
    """


# Exception classes of HTTP and RPC libraries that mean "the transport or the server failed", matched by
# name so that the core imports none of those libraries.
_INFRA_NAMES = frozenset(
    {
        "TransportError",  # httpx (ConnectError, ReadTimeout, RemoteProtocolError, ... derive from it)
        "TimeoutException",  # httpx
        "ConnectionError",  # requests
        "APIConnectionError",  # openai
        "APITimeoutError",  # openai
        "InternalServerError",  # openai: HTTP 5xx
        "ServiceUnavailableError",
        "ClientConnectionError",  # aiohttp (ServerDisconnectedError, ClientConnectorError, ...)
        "ClientPayloadError",  # aiohttp: a body cut short or malformed
        "ServerTimeoutError",  # aiohttp
    }
)


def is_infra_error(e: BaseException) -> bool:
    """Whether an exception is an infrastructure failure (see :class:`InfraError`)."""
    if isinstance(e, (InfraError, ConnectionError, TimeoutError)):
        return True
    return any(c.__name__ in _INFRA_NAMES for c in type(e).__mro__)
