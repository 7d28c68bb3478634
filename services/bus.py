"""A service's typed view of the Zenoh bus.

Zenoh runs every callback on its own thread and a callback that blocks can
stall the whole session, so callbacks here only put the query or sample on a
:class:`Worker`'s queue; the worker thread decodes, validates, calls the
handler and replies.  One worker serialises a service's handlers, so its core
needs no locks of its own.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from typing import Callable

from shared import keys as keymod
from shared.messages import Reply
from shared.schema import Envelope, Message, SchemaError, decode, encode

log = logging.getLogger(__name__)


class BusError(RuntimeError):
    """A request that got no usable answer."""


class Worker:
    """One thread draining a queue of callables, in order."""

    def __init__(self, name: str):
        self.name = name
        self._q: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[[], None]) -> None:
        self._q.put(fn)

    def _run(self) -> None:
        while True:
            fn = self._q.get()
            if fn is None:
                return
            try:
                fn()
            except Exception:  # a handler bug must not kill the worker
                log.exception("unhandled error in worker %s", self.name)

    def close(self, timeout: float = 2.0) -> None:
        self._q.put(None)
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)


Handler = Callable[[keymod.KeyParts, Envelope | None, Message | None], Message]


class Bus:
    def __init__(self, session, keys: keymod.Keys, service: str, instance: str,
                 clock: Callable[[], float] = time.time):
        self.session = session
        self.keys = keys
        self.service = service
        self.instance = instance
        self.src = f"{service}/{instance}"
        self.clock = clock
        self._seq = itertools.count(1)
        self._publishers: dict[str, object] = {}
        self._handles: list = []
        self._lock = threading.Lock()

    # --- encoding ------------------------------------------------------------------
    def encode(self, msg: Message, t: float | None = None) -> bytes:
        return encode(msg, src=self.src, seq=next(self._seq), t=self.clock() if t is None else t)

    # --- telemetry -----------------------------------------------------------------
    def publish(self, key: str, msg: Message, t: float | None = None) -> None:
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                import zenoh

                # BLOCK: telemetry is small and must not be dropped (a session record is built from it).
                pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._publishers[key] = pub
        pub.put(self.encode(msg, t))

    def subscribe(self, key: str, handler: Callable[[str, Envelope, Message], None], worker: Worker,
                  expect: type[Message] | None = None):
        """Decode each sample on `worker` and call handler(key, envelope, message)."""

        def run(sample_key: str, payload: bytes) -> None:
            try:
                env, msg = decode(payload, expect)
            except SchemaError as exc:
                log.warning("dropped a bad sample on %s: %s", sample_key, exc)
                return
            handler(sample_key, env, msg)

        def callback(sample) -> None:
            worker.submit(lambda k=str(sample.key_expr), p=sample.payload.to_bytes(): run(k, p))

        sub = self.session.declare_subscriber(key, callback)
        self._handles.append(sub)
        return sub

    # --- requests ------------------------------------------------------------------
    def serve(self, key: str, handler: Handler, worker: Worker, expect: type[Message] | None = None):
        """A queryable whose handler runs on `worker` and returns the reply message.

        A payload that fails validation, a key that does not parse and a handler
        that raises ValueError are all answered with a rejected Reply naming the
        reason; nothing else happens.
        """

        concrete = "*" not in key

        def run(query) -> None:
            # Answer on our own key (a wildcard query then gets one reply per service), or, for a
            # wildcard queryable such as cmd/*, on the concrete key that was asked.
            qkey = key if concrete else str(query.key_expr)
            try:
                parts = keymod.parse(qkey)
                if query.payload is None:
                    if expect is not None:
                        raise SchemaError(f"a {expect.TYPE} payload is required")
                    env, msg = None, None
                else:
                    env, msg = decode(query.payload.to_bytes(), expect)
                reply = handler(parts, env, msg)
            except (SchemaError, keymod.KeyError_, ValueError) as exc:
                reply = Reply(accepted=False, reason=str(exc))
            except Exception as exc:  # a bug: still answer, never leave the caller waiting
                log.exception("handler for %s failed", qkey)
                reply = Reply(accepted=False, reason=f"internal error: {type(exc).__name__}: {exc}")
            try:
                query.reply(qkey, self.encode(reply))
            finally:
                query.drop()

        qable = self.session.declare_queryable(key, lambda q: worker.submit(lambda: run(q)))
        self._handles.append(qable)
        return qable

    def request(self, key: str, msg: Message | None = None, *, timeout: float = 10.0,
                expect: type[Message] | None = None) -> Message:
        """Send a query and decode its first reply; raises BusError if none came."""
        payload = self.encode(msg) if msg is not None else None
        replies = self.session.get(key, payload=payload, timeout=timeout)
        errors = []
        for r in replies:
            if r.ok is None:
                errors.append(r.err.payload.to_bytes().decode(errors="replace"))
                continue
            try:
                _, out = decode(r.ok.payload.to_bytes())
            except SchemaError as exc:
                errors.append(str(exc))
                continue
            if expect is not None and not isinstance(out, (expect, Reply)):
                errors.append(f"expected {expect.TYPE}, got {out.TYPE}")
                continue
            return out
        raise BusError(f"no answer on {key} within {timeout:g} s" + (f": {'; '.join(errors)}" if errors else
                       " (is the service running?)"))

    def close(self) -> None:
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:
                pass
        self._handles.clear()
        for p in self._publishers.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._publishers.clear()
