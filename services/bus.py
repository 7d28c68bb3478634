"""A service's typed view of the bus (Zenoh between processes, memory in unit tests).

Which message a key carries is the subject registry's word (shared/protocol/subjects.py):
publish, subscribe, serve and request take each key's types from it, so a call site
cannot disagree with the table that docs/PROTOCOL.md is generated from.

Zenoh runs every callback on its own thread and a callback that blocks can
stall the whole session, so callbacks here only put the query or sample on a
:class:`Worker`'s queue; the worker thread decodes, validates, calls the
handler and replies.  One worker serialises a service's handlers, so its core
needs no locks of its own.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import os
import queue
import threading
import time
from typing import Callable

from shared.protocol import keys as keymod
from shared.protocol import subjects
from shared.protocol.messages import Reply
from services.transport import IncomingQuery, Transport, ZenohTransport, as_transport
from shared.protocol.schema import Envelope, Message, SchemaError, decode, encode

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


def _subject(key: str, direction: str) -> subjects.Subject:
    subject = subjects.subject_for(key)
    if subject is None or subject.direction != direction:
        raise ValueError(f"{key} is not a {direction} subject in shared/protocol/subjects.py")
    return subject


class InlineWorker:
    """A Worker that runs each job at once on the caller's thread: for in-process runs, where
    nothing else is waiting and the order of events must be the caller's."""

    name = "inline"

    def submit(self, fn: Callable[[], None]) -> None:
        fn()

    def close(self, timeout: float = 2.0) -> None:
        pass


Handler = Callable[[keymod.KeyParts, Envelope | None, Message | None], Message]
# A command's handler: the request's envelope and its message, of the type the subject registry
# gives that verb (the bus has checked it), to the reply.
VerbHandler = Callable[[Envelope | None, Message | None], Message]


class Bus:
    """A service's typed view of the bus over a Transport (Zenoh, or memory in tests); a bare
    zenoh session is wrapped in a ZenohTransport."""

    def __init__(self, link, keys: keymod.Keys, service: str, instance: str,
                 clock: Callable[[], float] = time.time, login: str | None = None):
        self.transport: Transport = as_transport(link)
        self.keys = keys
        self.service = service
        self.instance = instance
        self.src = f"{service}/{instance}"
        # The login this process's session opened with (its commands are signed by/<login>); on a
        # router without logins, the service's name.
        self.login = login or os.environ.get("BEAMLOCK_USER") or service
        self.clock = clock
        self._seq = itertools.count(1)
        self._handles: list = []

    # --- encoding ------------------------------------------------------------------
    def encode(self, msg: Message, t: float | None = None) -> bytes:
        return encode(msg, src=self.src, seq=next(self._seq), t=self.clock() if t is None else t)

    # --- telemetry -----------------------------------------------------------------
    def publish(self, key: str, msg: Message, t: float | None = None) -> None:
        """Publish telemetry; the key must be a telemetry subject and msg its type (a bug otherwise)."""
        subject = _subject(key, "telemetry")
        subject.check_telemetry(msg, key)
        # With the subject's QoS: DROP for telemetry (a cut-off subscriber must not stall the publisher).
        self.transport.put(key, self.encode(msg, t), subject.qos)

    def subscribe(self, key: str, handler: Callable[[str, Envelope, Message], None], worker: Worker):
        """Decode each sample on `worker` as its subject's type and call handler(key, envelope, message)."""

        def run(sample_key: str, payload: bytes) -> None:
            try:
                subjects.check_size(sample_key, len(payload))
                env, msg = decode(payload, subjects.telemetry_type(sample_key))
            except SchemaError as exc:
                log.warning("dropped a bad sample on %s: %s", sample_key, exc)
                return
            handler(sample_key, env, msg)

        sub = self.transport.subscribe(key, lambda k, p: worker.submit(lambda: run(k, p)))
        self._handles.append(sub)
        return sub

    # --- requests ------------------------------------------------------------------
    def serve(self, key: str, handler: Handler, worker: Worker):
        """A queryable whose handler runs on `worker` and returns the reply message.

        The request's payload is decoded and checked against the subject of the key asked
        (a wildcard queryable such as cmd/* serves several); a key the registry does not
        know reaches the handler undecided, so it can name the verbs it has.  A payload
        that fails validation, a key that does not parse and a handler that raises
        ValueError are all answered with a rejected Reply naming the reason; nothing else
        happens.
        """

        command = keymod.is_command(key)
        declared = keymod.command_queryable(key) if command else key
        concrete = "*" not in declared

        def run(query: IncomingQuery) -> None:
            # Answer on our own key (a wildcard query then gets one reply per service), or, for a
            # wildcard queryable such as cmd/**, on the concrete key that was asked.
            qkey = key if concrete else query.key
            try:
                parts = keymod.parse(qkey)
                if command and not parts.by:
                    raise ValueError(f"a command names its sender's login: send it on {qkey}/{keymod.BY}/<login>")
                if query.payload is not None:
                    subjects.check_size(qkey, len(query.payload))  # before anything unpacks it
                env, msg = (None, None) if query.payload is None else decode(query.payload)
                if env is not None and parts.by:
                    env = dataclasses.replace(env, login=parts.by)
                subject = subjects.subject_for(qkey)
                if subject is not None:
                    subject.check_request(msg, qkey)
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

        qable = self.transport.serve(declared, lambda q: worker.submit(lambda: run(q)))
        self._handles.append(qable)
        return qable

    def serve_verbs(self, service: str, verbs: dict[str, VerbHandler], worker: Worker):
        """A service's commands, <service>/cmd/<verb>, from a table of verb -> handler (keelson's
        serve_rpc): each handler gets a request the registry has already checked for its verb; a
        verb not in the table is refused, naming those that are.  Every verb must be a subject of the
        registry (shared/protocol/subjects.py), or the service does not start."""
        undeclared = [v for v in verbs if subjects.subject_for(self.keys.cmd(service, v)) is None]
        if undeclared:
            raise ValueError(f"{service}: verbs the subject registry does not declare: {', '.join(undeclared)}")
        known = ", ".join(verbs)

        def dispatch(parts: keymod.KeyParts, env: Envelope | None, msg: Message | None) -> Message:
            handler = verbs.get(parts.name)
            if handler is None:
                return Reply(accepted=False, reason=f"unknown verb {parts.name!r}; known: {known}")
            return handler(env, msg)

        return self.serve(self.keys.cmd_all(service), dispatch, worker)

    def request(self, key: str, msg: Message | None = None, *, timeout: float = 10.0,
                replier: str | None = None) -> Message:
        """Send a query and decode its first good answer (see ask)."""
        return self.ask(key, msg, timeout=timeout, replier=replier)[0]

    def ask(self, key: str, msg: Message | None = None, *, timeout: float = 10.0,
            replier: str | None = None) -> tuple[Message, str]:
        """The first answer of a type the subject answers with (a typed answer or a Reply), and the
        id of who gave it; with `replier`, answers from anyone else are ignored (a result is
        trusted only from the service that owns it).  A wildcard key (every service's state) has
        no one subject: any decodable answer is taken.  Raises BusError, saying how long it
        waited, when no such answer came within timeout."""
        t0 = time.monotonic()
        errors: list[str] = []
        for out, who in self._answers(key, msg, timeout, errors):
            if replier is None or who == replier:
                return out, who
            errors.append(f"ignored an answer from {who}, not the {replier} asked")
        waited = time.monotonic() - t0
        why = "; ".join(errors) if errors else (
            f"waited the whole {timeout:g} s" if waited >= 0.95 * timeout else
            f"nothing serves it (timeout {timeout:g} s): is the service running?")
        raise BusError(f"no answer on {key} after {waited:.1f} s ({why}){self.refusal_hint(key)}")

    def answers(self, key: str, msg: Message | None = None, *, timeout: float = 10.0) -> list[tuple[Message, str]]:
        """Every good answer, with who gave it, once each replier is done (or timeout passed)."""
        return list(self._answers(key, msg, timeout, []))

    def refusal_hint(self, key: str) -> str:
        """What to add to "no answer" when a secured router would have dropped the request (it drops
        a denied query without a word): this login may not send it there, and who may."""
        from services.router_acl import logins_that_may_ask, may_ask  # the policy, built on first use

        if may_ask(self.login, key) is not False:
            return ""
        who = ", ".join(logins_that_may_ask(key)) or "no login"
        return f"; on a router with logins, {self.login!r} may not send it ({who} may: docs/SECURITY.md section 2)"

    def sign(self, key: str) -> str:
        """A command key as this login sends it (by/<login>); any other key as it is."""
        return keymod.as_sent(key, self.login)

    def _answers(self, key: str, msg: Message | None, timeout: float, errors: list[str]):
        key = self.sign(key)
        subject = subjects.subject_for(key)
        if subject is not None:
            subject.check_request(msg, key)  # a wrong payload is this caller's bug: never sent
        payload = self.encode(msg) if msg is not None else None
        for ok, err, who in self.transport.get(key, payload, timeout):
            if ok is None:
                errors.append(err)
                continue
            try:
                _, out = decode(ok)
            except SchemaError as exc:
                errors.append(str(exc))
                continue
            if subject is not None and type(out) not in subject.answer_types():
                errors.append(f"{key} answered with a {out.TYPE}")
                continue
            yield out, who

    # --- liveliness ----------------------------------------------------------------
    def declare_token(self, key: str):
        """A liveliness token: watchers see it while this process is up (and its lease holds)."""
        token = self.transport.declare_token(key)
        self._handles.append(token)
        return token

    def watch_liveliness(self, key: str, on_change: Callable[[keymod.KeyParts, bool], None], worker: Worker,
                         history: bool = True):
        """on_change(parts of the token's key, alive) on `worker` for each token coming or going."""

        def cb(token_key: str, alive: bool) -> None:
            try:
                parts = keymod.parse(token_key)
            except keymod.KeyError_:
                return
            worker.submit(lambda: on_change(parts, alive))

        sub = self.transport.watch_liveliness(key, cb, history)
        self._handles.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare what this Bus declared (the transport itself is closed by its owner)."""
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:
                pass
        self._handles.clear()
        if isinstance(self.transport, ZenohTransport):
            self.transport.undeclare_publishers()
