"""What the Bus needs of a network, as one small interface with two implementations:
Zenoh (here) for the services' real links, and memory (services/memory.py) so every
service core and adapter is tested in one process with no router.

The interface is Zenoh's model, cut to what beamlock uses: puts, subscribers,
queryables and gets with a bounded wait, liveliness tokens and their watchers.
Callbacks must return at once (the Bus only queues work on them), as in Zenoh,
where a callback that blocks stalls the session.
"""

from __future__ import annotations

import threading
from typing import Callable, Iterator, NamedTuple, Protocol

from shared.protocol.subjects import QoS


class Handle(Protocol):
    def undeclare(self) -> None: ...


class IncomingQuery(Protocol):
    """A request as a queryable sees it."""

    key: str                  # the key the requester asked (may be a wildcard)
    payload: bytes | None     # None: the request carried no payload

    def reply(self, key: str, payload: bytes) -> None: ...
    def drop(self) -> None:
        """Done answering: the requester stops waiting for this queryable."""


class ReplyItem(NamedTuple):
    """One answer to a get: a payload, or an error text, and who answered.

    `replier` is the answering session's id as the network states it (Zenoh's replier id:
    the router forwards it, a sender cannot choose it), so a client that got its session
    from one agent can take the session's result from that agent alone."""

    payload: bytes | None
    error: str | None
    replier: str


class Transport:
    """Base of the two transports; Bus accepts one of these (or a bare zenoh session)."""

    def put(self, key: str, payload: bytes, qos: QoS = QoS()) -> None:
        """Publish; qos is the subject's (shared/protocol/subjects.py): congestion control, priority, express."""
        raise NotImplementedError

    def subscribe(self, key: str, on_sample: Callable[[str, bytes], None]) -> Handle:
        raise NotImplementedError

    def serve(self, key: str, on_query: Callable[[IncomingQuery], None]) -> Handle:
        raise NotImplementedError

    def get(self, key: str, payload: bytes | None, timeout: float) -> Iterator[ReplyItem]:
        raise NotImplementedError

    def declare_token(self, key: str) -> Handle:
        raise NotImplementedError

    def watch_liveliness(self, key: str, on_change: Callable[[str, bool], None], history: bool = True) -> Handle:
        """on_change(token key, alive) for each token appearing or going; with history, the tokens
        already there are reported first."""
        raise NotImplementedError

    @property
    def id(self) -> str:
        """This end's id, as the repliers it answers for are known (ReplyItem.replier)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _ZenohQuery:
    def __init__(self, query):
        self._q = query
        self.key = str(query.key_expr)
        self.payload = None if query.payload is None else query.payload.to_bytes()

    def reply(self, key: str, payload: bytes) -> None:
        # Zenoh's default, BLOCK: a dropped reply would leave a requester with a long wait (the mount's
        # sim driver waits up to an hour for a slew) waiting for nothing.  A reply to a client whose
        # link is down may hold the router's traffic from this service until that client's lease
        # lapses (2 s): the mount's stop then waits longer (its driver allows 5 s) and is sent again.
        self._q.reply(key, payload)

    def drop(self) -> None:
        self._q.drop()


class ZenohTransport(Transport):
    """A zenoh.Session behind the Transport interface."""

    def __init__(self, session):
        self.session = session
        self._publishers: dict[tuple[str, QoS], object] = {}
        self._lock = threading.Lock()

    def put(self, key: str, payload: bytes, qos: QoS = QoS()) -> None:
        with self._lock:  # one publisher per key, declared on first use with the subject's QoS
            pub = self._publishers.get((key, qos))
            if pub is None:
                import zenoh

                cc = zenoh.CongestionControl.BLOCK if qos.congestion == "block" else zenoh.CongestionControl.DROP
                pub = self._publishers[(key, qos)] = self.session.declare_publisher(
                    key, congestion_control=cc, priority=getattr(zenoh.Priority, qos.priority.upper()),
                    express=qos.express)
        pub.put(payload)

    def subscribe(self, key, on_sample):
        return self.session.declare_subscriber(
            key, lambda s: on_sample(str(s.key_expr), s.payload.to_bytes()))

    def serve(self, key, on_query):
        return self.session.declare_queryable(key, lambda q: on_query(_ZenohQuery(q)))

    def get(self, key, payload, timeout):
        import zenoh

        # Every reply, not the latest per key: two instances that answer on one key (each worker's
        # `worker/state`) are two answers (zenoh's default consolidation kept one of them).
        for r in self.session.get(key, payload=payload, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
            replier = str(r.replier_id.zid) if r.replier_id is not None else ""
            if r.ok is None:
                yield ReplyItem(None, r.err.payload.to_bytes().decode(errors="replace"), replier)
            else:
                yield ReplyItem(r.ok.payload.to_bytes(), None, replier)

    def declare_token(self, key):
        return self.session.liveliness().declare_token(key)

    def watch_liveliness(self, key, on_change, history=True):
        import zenoh

        def cb(sample) -> None:
            on_change(str(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)

        return self.session.liveliness().declare_subscriber(key, cb, history=history)

    @property
    def id(self) -> str:
        return str(self.session.zid())

    def undeclare_publishers(self) -> None:
        for p in self._publishers.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._publishers.clear()

    def close(self) -> None:
        self.undeclare_publishers()
        self.session.close()


def as_transport(link) -> Transport:
    """A Transport as it is, or a zenoh session wrapped in one."""
    return link if isinstance(link, Transport) else ZenohTransport(link)
