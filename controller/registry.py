"""Choosing a class by name: controllers, plants and estimators are all looked up this way.

A registry maps a public name (``"mpc"``, ``"can"``, ``"augmented"``) to ``"module:Class"``
and imports the module only when that name is asked for, so choosing the simulator never
imports python-can and ``exotutor --help`` imports no numerical kernel. Building checks the
keywords against the class's signature first, so a typo is refused with the allowed names
instead of a ``TypeError`` from deep inside a constructor.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Iterator, Mapping
from typing import Any

from controller.errors import ConfigError


class Registry:
    """Name -> lazily imported class, with the keyword check every factory needs.

    Args:
        field: how a person names the choice in errors (``controller.kind``, ``plant``).
        entries: name -> ``"module:Class"``.
        param_prefix: how a bad keyword is named in errors (``controller``, ``plant``).
        positional: constructor parameters the factory passes itself (never user keywords).
        noun: what a keyword is called in errors (``parameter``, ``option``).
    """

    def __init__(
        self,
        field: str,
        entries: Mapping[str, str],
        *,
        param_prefix: str,
        positional: tuple[str, ...] = (),
        noun: str = "parameter",
    ) -> None:
        self.field = field
        self.entries = dict(entries)
        self.param_prefix = param_prefix
        self.positional = positional
        self.noun = noun

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.entries)

    def __getitem__(self, name: str) -> str:
        return self.entries[name]

    def __len__(self) -> int:
        return len(self.entries)

    def names(self) -> list[str]:
        """The registered names, in registration order."""
        return list(self.entries)

    def resolve(self, name: str) -> type[Any]:
        """The class registered as ``name`` (its module is imported now).

        Raises:
            ConfigError: an unknown name (the message lists the allowed ones).
        """
        try:
            target = self.entries[name]
        except KeyError:
            raise ConfigError(
                f"{self.field} = {name!r}: allowed values are {', '.join(self.entries)}"
            ) from None
        module_name, class_name = target.split(":")
        cls: type[Any] = getattr(importlib.import_module(module_name), class_name)
        return cls

    def accepted(self, cls: type[Any]) -> list[str] | None:
        """The keywords ``cls`` takes from a user (None: it takes any, ``**kwargs``)."""
        params = inspect.signature(cls).parameters
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            return None
        return [p for p in params if p != "self" and p not in self.positional]

    def check(self, name: str, params: Mapping[str, Any]) -> type[Any]:
        """The class of ``name`` once ``params`` are known to be its keywords.

        Raises:
            ConfigError: an unknown name, or a keyword the class does not take (the message
                names it and lists the allowed ones).
        """
        cls = self.resolve(name)
        accepted = self.accepted(cls)
        if accepted is not None:
            unknown = sorted(set(params) - set(accepted))
            if unknown:
                raise ConfigError(
                    f"{self.param_prefix}.{unknown[0]}: not a{'n' if self.noun[0] in 'aeiou' else ''} "
                    f"{self.noun} of "
                    f"{self.param_prefix} {name!r}; allowed: {', '.join(accepted) or 'none'}"
                )
        return cls

    def build(self, name: str, *args: Any, **params: Any) -> Any:
        """``cls(*args, **params)`` for the class registered as ``name``, keywords checked."""
        return self.check(name, params)(*args, **params)
