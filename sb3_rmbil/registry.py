"""One registry helper for every kind of named, swappable part (solvers, structures, noise modes, presets, methods...).

A :class:`Registry` is a dict with a name for its kind; :meth:`Registry.get` returns the entry or raises the same clear
``ValueError`` everywhere, listing the valid names (torchdiffeq's ``SOLVERS`` and SB3's ``policy_aliases`` do the
same, each in its own words).

Example:
    >>> SOLVERS = Registry("ODE solver", {"rk4": ..., "dopri5": ...})
    >>> SOLVERS.get("adams")
    ValueError: Unknown ODE solver 'adams'; valid names are ['dopri5', 'rk4'].
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Generic, TypeVar

V = TypeVar("V")


class Registry(dict[str, V], Generic[V]):
    """A ``dict`` of named entries of one kind, whose lookups fail with a message that lists the valid names.

    Args:
        kind: What an entry is, for messages (``"ODE solver"``, ``"preset"``).
        entries: The initial entries.
        hints: Extra advice for particular unknown names (e.g. ``{"adams": "use 'dopri5'"}``).
    """

    def __init__(self, kind: str, entries: Mapping[str, V] | None = None, hints: Mapping[str, str] | None = None) -> None:
        super().__init__(entries or {})
        self.kind = kind
        self.hints = dict(hints or {})

    def get(self, name: str) -> V:  # type: ignore[override]
        """The entry registered as ``name``.

        Raises:
            ValueError: If ``name`` is not registered, listing the valid names.
        """
        self.check(name)
        return self[name]

    def check(self, name: str) -> str:
        """Returns ``name`` if it is registered.

        Raises:
            ValueError: ``Unknown <kind> <name>; valid names are [...]`` (plus a hint for that name, if any).
        """
        if not isinstance(name, str) or name not in self:
            hint = f" {self.hints[name]}" if isinstance(name, str) and name in self.hints else ""
            raise ValueError(f"Unknown {self.kind} {name!r}; valid names are {sorted(self)}.{hint}")
        return name

    def check_all(self, names: Iterable[str]) -> list[str]:
        """Checks every name of ``names`` (see :meth:`check`) and returns them as a list."""
        return [self.check(n) for n in names]
