"""The satphase error hierarchy.

Every error satphase raises on purpose is a :class:`SatphaseError`. Lower-level errors
(OSError, struct.error, mcap's exceptions, yaml's) are translated at the boundary with
``raise ... from err`` so that callers, the CLI above all, catch exactly one family.
This module imports nothing but the standard library, so every layer may use it.
"""


class SatphaseError(Exception):
    """Base class of every error satphase raises on purpose."""


class UsageError(SatphaseError):
    """Bad command-line usage found after parsing (a missing input, clashing output names):
    the CLI exits 2 for it, as for an argparse error."""


class ParameterError(SatphaseError):
    """An invalid parameter. The message names the parameter."""

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"parameter '{name}': {reason}")
        self.name = name
        self.reason = reason


class ParameterFileError(ParameterError):
    """A parameter file that cannot be read or holds no section for the node. The message
    names the file as a parameter file."""

    def __init__(self, path: str, reason: str) -> None:
        SatphaseError.__init__(self, f'parameter file {path}: {reason}')
        self.name = path
        self.reason = reason


class IntegrationError(SatphaseError):
    """The integrator could not cross a telemetry interval within its substep budget."""


class ScenarioError(SatphaseError):
    """An unknown scenario or invalid scenario settings."""


class BagError(SatphaseError):
    """A bag cannot be read or written."""


class MissingTopicsError(BagError):
    """A bag lacks the topics a command needs; the message lists those it has."""


class DecodeError(SatphaseError):
    """Bytes that are not a valid serialized message of the expected type (or a value that
    the wire format cannot carry). A bad wire message is not a bag error: a live node
    counts it as ``malformed`` as the replay does."""
