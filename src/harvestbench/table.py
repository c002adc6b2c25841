"""The extension tables: one small type for every point a user extends by name (planners,
detectors, segmenters, executors, figures, providers, metrics, crops). A `Table` maps names to
entries in registration order; registering a name twice is an error unless asked to replace, and
an unknown name is an error that lists the known ones (docs/extending.md)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Generic, TypeVar

T = TypeVar("T")


class UnknownName(KeyError, ValueError):
    """A name no table entry has; the message lists the known names. It is a KeyError (a mapping
    lookup) and a ValueError (a bad value in a config or on the command line)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class DuplicateName(ValueError):
    """A name registered twice without `replace=True`."""


class Table(Mapping[str, T], Generic[T]):
    """Names -> entries of one kind (e.g. "planner"), in registration order.

    A Mapping: `table[name]` (UnknownName listing the known names), `name in table`, `get`,
    iteration over the names, `values()`, `items()`, `len`.
    """

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T, *, replace: bool = False) -> T:
        """Add `entry` under `name`; a name already registered is an error unless `replace` (which
        keeps the name's place in the order). Returns the entry."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.kind} name is a non-empty string, got {name!r}")
        if name in self._entries and not replace:
            raise DuplicateName(f"{self.kind} {name!r} is already registered (pass replace=True to replace it)")
        self._entries[name] = entry
        return entry

    def unregister(self, name: str) -> T:
        """Remove a name's entry and return it (an unknown name is UnknownName)."""
        entry = self[name]
        del self._entries[name]
        return entry

    @contextmanager
    def registered(self, name: str, entry: T, *, replace: bool = False) -> Iterator[T]:
        """Register `entry` for the `with` block only; the table is as before afterwards (tests)."""
        had = name in self._entries
        before = self._entries.get(name)
        self.register(name, entry, replace=replace)
        try:
            yield entry
        finally:
            if had:
                self._entries[name] = before  # type: ignore[assignment]  # its place in the order is kept
            else:
                self._entries.pop(name, None)

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def unknown(self, name: object) -> UnknownName:
        """The error of a name this table lacks (for callers that check before they look up)."""
        known = ", ".join(self._entries) or "none"
        return UnknownName(f"unknown {self.kind} {name!r}; known {self.kind}s: {known}")

    def known(self, name: str) -> str:
        """`name` itself where the table has it, else its `unknown` error (for validators)."""
        if name not in self:
            raise self.unknown(name)
        return name

    def __getitem__(self, name: str) -> T:
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            raise self.unknown(name) from None

    def __contains__(self, name: object) -> bool:
        try:
            return name in self._entries
        except TypeError:
            return False

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Table({self.kind!r}: {', '.join(self._entries)})"
