"""The project's exception hierarchy: every input check raises one of these."""

from __future__ import annotations

__all__ = ["ConfigError", "MessageError", "RecordingError", "SolverError", "SwarmError"]


class SwarmError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(SwarmError, ValueError):
    """A parameter is outside what is allowed. The message names the value and the allowed range."""

    def __init__(self, name: str, value: object, allowed: str) -> None:
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{name}={value!r} is invalid: allowed {allowed}")


class SolverError(SwarmError, RuntimeError):
    """A QP could not be solved (infeasible, numerical failure)."""


class MessageError(SwarmError, ValueError):
    """A message failed validation; `reason` is a short tag used for counting drops."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class RecordingError(ConfigError):
    """A file given on the command line is not a usable recording (not MCAP, truncated, no run).

    A ConfigError, so the CLI reports it in one line with exit code 2 like any bad input."""

    def __init__(self, detail: str) -> None:
        SwarmError.__init__(self, detail)
        self.name, self.value, self.allowed = "FILE", None, detail
