"""A bounded store of derived objects by key, most recently used kept.

IDAS integrators per output grid, modal linearisations per reference state, CasADi maps per
point count: each is built in milliseconds to seconds and asked for again by the next run on
the same grid or parameters. Every such store is a :class:`Memo` in a named field of the
object it derives from (:class:`pzh.model.Derived` on a model), so what is kept, by whom and
how many is declared in one place.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import Any


class Memo:
    """The ``keep`` most recently used values by key."""

    def __init__(self, keep: int) -> None:
        self.keep = keep
        self._store: dict[Hashable, Any] = {}

    def get(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """The value for ``key``, built by ``build()`` when missing (the least recently used
        is then dropped beyond ``keep``)."""
        store = self._store
        if key in store:
            store[key] = store.pop(key)  # most recent last
            return store[key]
        value = store[key] = build()
        while len(store) > self.keep:
            del store[next(iter(store))]
        return value

    def find(self, key: Hashable) -> Any:
        """The value for ``key`` (marked as used), or None."""
        if key not in self._store:
            return None
        return self.get(key, lambda: None)

    def put(self, key: Hashable, value: Any) -> None:
        """Keep ``value`` for ``key`` (replacing any)."""
        self._store.pop(key, None)
        self.get(key, lambda: value)

    def clear(self) -> None:
        self._store.clear()
