"""A registry of named components (tasks, failure modes, encoders, ...), filled by decorators."""

from __future__ import annotations

from collections.abc import Callable, Iterator


class Registry[T]:
    """Maps names to components. A duplicate name is an error; an unknown name raises an
    `UnknownNameError` (a `ValueError`) whose message lists the valid names."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self._items: dict[str, T] = {}

    def register(self, name: str) -> Callable[[T], T]:
        def add(item: T) -> T:
            if name in self._items:
                raise ValueError(f"duplicate {self.kind} name {name!r}")
            self._items[name] = item
            return item

        return add

    def get(self, name: str) -> T:
        try:
            return self._items[name]
        except KeyError:
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; valid: {', '.join(sorted(self._items))}"
            ) from None

    def names(self) -> list[str]:
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())


class UnknownNameError(ValueError):
    """A name that no registry entry has; the message lists the valid ones."""
