"""The satphase error hierarchy.

Every error satphase raises on purpose is a :class:`SatphaseError`. Lower-level errors
(OSError, struct.error, mcap's exceptions, yaml's) are translated at the boundary with
``raise ... from err`` so that callers, the CLI above all, catch exactly one family.
This module imports nothing but the standard library, so every layer may use it.
"""


class SatphaseError(Exception):
    """Base class of every error satphase raises on purpose."""


class ParameterError(SatphaseError):
    """An invalid parameter. The message names the parameter."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"parameter '{name}': {reason}")
        self.name = name
        self.reason = reason


class TelemetryError(SatphaseError):
    """A telemetry sample was rejected. ``reason`` is a stable reason code."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f'{reason}: {detail}')
        self.reason = reason
        self.detail = detail


class IntegrationError(SatphaseError):
    """The integrator could not cross a telemetry interval within its substep budget."""


class ScenarioError(SatphaseError):
    """An unknown scenario or invalid scenario settings."""


class BagError(SatphaseError):
    """A bag cannot be read or written."""


class BagDamagedError(BagError):
    """A bag is damaged; ``messages_read`` messages before the damage were readable."""

    def __init__(self, message: str, messages_read: int = 0) -> None:
        super().__init__(message)
        self.messages_read = messages_read


class MissingTopicsError(BagError):
    """A bag lacks the topics a command needs; the message lists those it has."""
