"""The errors adlstate raises.

Every error is an :class:`AdlStateError`. Each subclass also inherits the
built-in exception a caller would naturally catch (``ValueError`` for bad
values, ``KeyError`` for unknown names, ``RuntimeError`` for calls made in
the wrong order), and keeps the offending value in ``.value`` so that code
handling the error never has to parse the message.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "AdlStateError",
    "AlreadySeededError",
    "DimensionMismatchError",
    "EmptySpaceError",
    "NonFiniteError",
    "NotSeededError",
    "ParameterError",
    "SchemaError",
    "ShapeError",
    "StoreError",
    "UnknownLabelError",
    "UnknownUserError",
]


class AdlStateError(Exception):
    """Base class of every error raised by adlstate.

    Parameters
    ----------
    message:
        The full, human-readable message.
    value:
        The offending value, kept for programmatic handling.
    """

    def __init__(self, message: str, value: Any = None) -> None:
        super().__init__(message)
        self.value = value

    def __str__(self) -> str:
        # KeyError would otherwise quote the message; keep it readable.
        return str(self.args[0]) if self.args else ""


class ParameterError(AdlStateError, ValueError):
    """A parameter has a value outside its documented domain."""


class AlreadySeededError(ParameterError):
    """The store has a seed and a new version was not asked for; ``.value`` is its version."""


class ShapeError(AdlStateError, ValueError):
    """An array has the wrong number of dimensions or the wrong shape."""


class NonFiniteError(AdlStateError, ValueError):
    """An array holds NaN or infinity."""


class DimensionMismatchError(AdlStateError, ValueError):
    """An embedding's dimension differs from the space's."""


class EmptySpaceError(AdlStateError, ValueError):
    """A score was asked of a space that holds no class."""


class UnknownLabelError(AdlStateError, KeyError):
    """A class label is not in the space."""


class UnknownUserError(AdlStateError, KeyError):
    """A user is not known to the store."""


class NotSeededError(AdlStateError, RuntimeError):
    """The tracker was used before :meth:`Tracker.seed`."""


class StoreError(AdlStateError, RuntimeError):
    """The store cannot be opened or written."""


class SchemaError(StoreError):
    """The database is not an adlstate store, or has an unknown schema."""
