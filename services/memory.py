"""The bus in memory: a hub that routes puts, gets and liveliness between the transports of
several services in one process, the way a Zenoh router does between processes.

What it keeps of Zenoh: key expressions with `*` and `**` (shared.protocol.keys.intersects),
a get that collects one answer per matching queryable and ends when each has
dropped its query or the timeout passes, a query answered on the queryable's own
worker, liveliness tokens whose watchers see them come and go (with history), and
callbacks that must not block.  What it leaves out: the network, so its tests need
none (`unshare -n make test-fast`).
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Callable

from services.transport import ReplyItem, Transport
from shared.protocol.keys import intersects
from shared.protocol.subjects import QoS


@dataclass
class _Entry:
    key: str
    callback: Callable
    owner: "MemoryTransport"
    id: int = 0


class _Handle:
    def __init__(self, undeclare: Callable[[], None]):
        self._undeclare = undeclare
        self._done = False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._undeclare()


class MemoryHub:
    """The router: every MemoryTransport made by transport() shares this hub."""

    def __init__(self):
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self.subscribers: list[_Entry] = []
        self.queryables: list[_Entry] = []
        self.tokens: list[_Entry] = []
        self.watchers: list[_Entry] = []

    def transport(self) -> "MemoryTransport":
        return MemoryTransport(self)

    def _add(self, table: list[_Entry], entry: _Entry) -> _Entry:
        with self._lock:
            entry.id = next(self._ids)
            table.append(entry)
        return entry

    def _remove(self, table: list[_Entry], entry: _Entry) -> bool:
        with self._lock:
            if entry in table:
                table.remove(entry)
                return True
        return False

    def _matching(self, table: list[_Entry], key: str) -> list[_Entry]:
        with self._lock:
            return [e for e in table if intersects(e.key, key)]


@dataclass
class _Query:
    """One queryable's view of a get; replies go to the requester's queue, with the answering
    transport's id (what Zenoh's replier id is over a router)."""

    key: str
    payload: bytes | None
    _out: queue.Queue
    _replier: str
    _done: bool = field(default=False)

    def reply(self, key: str, payload: bytes) -> None:
        if not self._done:
            self._out.put(ReplyItem(bytes(payload), None, self._replier))

    def drop(self) -> None:
        if not self._done:
            self._done = True
            self._out.put(None)


class MemoryTransport(Transport):
    def __init__(self, hub: MemoryHub):
        self.hub = hub
        self._id = uuid.uuid4().hex
        self._mine: list[tuple[list[_Entry], _Entry]] = []
        self.closed = False

    def _declare(self, table: list[_Entry], key: str, callback) -> _Entry:
        if self.closed:
            raise RuntimeError("this memory transport is closed")
        entry = self.hub._add(table, _Entry(key, callback, self))
        self._mine.append((table, entry))
        return entry

    def _handle(self, table: list[_Entry], entry: _Entry, on_remove: Callable[[], None] | None = None) -> _Handle:
        def undeclare() -> None:
            if self.hub._remove(table, entry) and on_remove is not None:
                on_remove()
        return _Handle(undeclare)

    @property
    def id(self) -> str:
        return self._id

    # --- pub/sub ---------------------------------------------------------------------------
    def put(self, key: str, payload: bytes, qos: QoS = QoS()) -> None:
        # In one process nothing is congested and nothing overtakes: the QoS has no effect here.
        if self.closed:
            return  # a closed link: nothing is sent, nothing raised (Zenoh's put never raises either)
        for sub in self.hub._matching(self.hub.subscribers, key):
            sub.callback(key, bytes(payload))

    def subscribe(self, key, on_sample):
        entry = self._declare(self.hub.subscribers, key, on_sample)
        return self._handle(self.hub.subscribers, entry)

    # --- queries ---------------------------------------------------------------------------
    def serve(self, key, on_query):
        entry = self._declare(self.hub.queryables, key, on_query)
        return self._handle(self.hub.queryables, entry)

    def get(self, key, payload, timeout):
        out: queue.Queue = queue.Queue()
        # A closed link reaches nobody: the requester sees no answer, as over a cut network.
        targets = [] if self.closed else self.hub._matching(self.hub.queryables, key)
        for q in targets:
            q.callback(_Query(key, None if payload is None else bytes(payload), out, q.owner.id))
        return self._replies(out, len(targets), time.monotonic() + timeout)

    @staticmethod
    def _replies(out: queue.Queue, pending: int, deadline: float):
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            try:
                item: ReplyItem | None = out.get(timeout=left)
            except queue.Empty:
                return
            if item is None:
                pending -= 1
            else:
                yield item

    # --- liveliness ------------------------------------------------------------------------
    def declare_token(self, key):
        entry = self._declare(self.hub.tokens, key, None)
        self._notify(key, True)
        return self._handle(self.hub.tokens, entry, lambda: self._notify(key, False))

    def _notify(self, key: str, alive: bool) -> None:
        for w in self.hub._matching(self.hub.watchers, key):
            w.callback(key, alive)

    def watch_liveliness(self, key, on_change, history=True):
        entry = self._declare(self.hub.watchers, key, on_change)
        if history:
            for token in self.hub._matching(self.hub.tokens, key):
                on_change(token.key, True)
        return self._handle(self.hub.watchers, entry)

    def close(self) -> None:
        """Like a session's close: everything this transport declared goes, and its tokens'
        watchers see them go (as the mount's watchdog does when a commander exits)."""
        if self.closed:
            return
        self.closed = True
        for table, entry in reversed(self._mine):
            if self.hub._remove(table, entry) and table is self.hub.tokens:
                self._notify(entry.key, False)
        self._mine.clear()
