"""The one registry of named components (tasks, failure modes, encoders, scorers, ODE solvers,
interventions, hand-off operators, drivers), filled by decorators or `add`. It imports nothing of
ours, so every layer can hold its own registries, and every unknown name is refused with the same
message."""

from __future__ import annotations

from collections.abc import Callable, Iterator


class Registry[T]:
    """Maps names to components of one `kind`, in the order they were registered. A duplicate
    name is an error; an unknown name raises an `UnknownNameError` (a `ValueError`) whose message
    lists the valid names."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        """A decorator that adds what it decorates under `name`."""

        def add(item: T) -> T:
            return self.add(name, item)

        return add

    def add(self, name: str, item: T) -> T:
        """`item` under `name` (a duplicate name is an error)."""
        if name in self._items:
            raise ValueError(f"duplicate {self.kind} name {name!r}")
        self._items[name] = item
        return item

    def remove(self, name: str) -> None:
        """Forget `name` (a plug-in's or a test's entry)."""
        self.get(name)
        del self._items[name]

    def get(self, name: str) -> T:
        try:
            return self._items[name]
        except KeyError:
            raise self.unknown(name) from None

    __getitem__ = get

    def unknown(self, name: str) -> UnknownNameError:
        """The error for a `name` this registry does not hold."""
        valid = ", ".join(self.names()) or "none registered"
        return UnknownNameError(f"unknown {self.kind} {name!r}; valid: {valid}")

    def names(self) -> list[str]:
        """The names, sorted."""
        return sorted(self._items)

    def items(self) -> list[tuple[str, T]]:
        """`(name, component)` in the order registered."""
        return list(self._items.items())

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        """The names in the order registered."""
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)


class UnknownNameError(ValueError):
    """A name that no registry entry has; the message lists the valid ones."""
