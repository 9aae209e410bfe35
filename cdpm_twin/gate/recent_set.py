"""A bounded set of the latest items (the stamps of the commands that got a verdict: a
rejection notice for one of them is forged or stale, and never overwrites the verdict)."""
from __future__ import annotations

import collections


class RecentSet:
    """The last `size` items added, for membership tests (bounded memory)."""

    def __init__(self, size: int):
        self._items: set = set()
        self._order: collections.deque = collections.deque()
        self._size = size

    def add(self, item) -> None:
        """Add `item`; the oldest goes when more than `size` are kept."""
        if item in self._items:
            return
        self._items.add(item)
        self._order.append(item)
        if len(self._order) > self._size:
            self._items.discard(self._order.popleft())

    def __contains__(self, item) -> bool:
        return item in self._items
