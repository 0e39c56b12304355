"""Exceptions of auvsym.

Misuse and bad input raise one of these; a claim of the paper that fails is a
result (see ``verification``), never an exception. All subclass ``ValueError``
so callers that only know the built-ins still catch them.
"""

__all__ = ["AuvsymError", "AuvsymRuntimeError", "FileValueError", "ScenarioError", "VehicleError", "ExpressionError",
           "GraphError", "PitchSingularityError", "InadmissibleError", "OutputError"]


class AuvsymError(ValueError):
    """Base class of every error auvsym raises for bad input or misuse."""


class AuvsymRuntimeError(RuntimeError):
    """A runtime failure (no C compiler, integrator failure, divergence):
    the CLI exits 3, keeping partial results."""


class FileValueError(AuvsymError):
    """A value read from a scenario or vehicle file is invalid.

    Parameters
    ----------
    source : str
        The file (or built-in name) the value came from.
    key : str
        Dotted key of the offending value, e.g. ``"gains.k_e1"``.
    value : object
        The offending value as read (quoted in the message by
        `auvsym.validation.short_repr`: at most 200 characters).
    reason : str
        What is wrong with it.
    """

    def __init__(self, source, key, value, reason):
        from .validation import short_repr, short_text
        self.source, self.key, self.value, self.reason = source, key, value, reason
        # the file's path and a key read from it (an unknown key) are file text: escaped for a
        # terminal and cut, like the value
        super().__init__(f"{short_text(source)}: {short_text(key)} = {short_repr(value)}: {reason}")


class ScenarioError(FileValueError):
    """A scenario file is invalid."""


class VehicleError(FileValueError):
    """A vehicle description is invalid."""


class ExpressionError(AuvsymError):
    """A reference expression is not in the safe whitelist grammar."""


class GraphError(AuvsymError):
    """A communication graph is invalid (not connected, bad edge, ...)."""


class PitchSingularityError(AuvsymError):
    """A pose reaches the Euler-angle singularity ``|theta| >= pi/2 - 1e-3``."""


class InadmissibleError(AuvsymError):
    """A parameter lies outside the range where the control law is defined."""


class OutputError(AuvsymError):
    """An output location cannot be used (exists as a file, not writable,
    locked by another run)."""
