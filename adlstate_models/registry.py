"""A registry of model names, as timm keeps one (``create_model``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from adlstate.errors import UnknownLabelError

__all__ = ["create_model", "list_models", "register_model"]

_REGISTRY: dict[str, Callable[..., Any]] = {}


def register_model(name: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator: make ``function(**config)`` buildable as ``create_model(name)``."""

    def register(function: Callable[..., Any]) -> Callable[..., Any]:
        _REGISTRY[name] = function
        return function

    return register


def list_models() -> list[str]:
    """The registered names, sorted."""
    return sorted(_REGISTRY)


def create_model(name: str, **config: Any) -> Any:
    """Build the model ``name``; keyword arguments override its configuration.

    Raises :class:`~adlstate.UnknownLabelError` naming the valid choices.
    """
    if not isinstance(name, str) or name not in _REGISTRY:
        raise UnknownLabelError(
            f"Unknown model {name!r}; choose one of {', '.join(list_models())}.", name
        )
    return _REGISTRY[name](**config)
