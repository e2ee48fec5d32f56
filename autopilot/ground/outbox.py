"""The bridge's bounded queues from its MAVLink side to its MQTT side (:class:`Outbox`): ``put_*``
never waits; when a queue is full its oldest message is dropped and counted
(:func:`dropped_text` says what was lost). Events (and acks) are sent before states.
"""

from __future__ import annotations

import asyncio
from collections import deque
from dataclasses import dataclass, field

@dataclass(frozen=True, kw_only=True)
class Publication:
    topic: str
    payload: bytes
    qos: int = 0
    retain: bool = False


@dataclass(kw_only=True)
class Outbox:
    """The bounded queues from the MAVLink side to the MQTT side. ``put_*`` never waits: when
    a queue is full its oldest message is dropped and counted. Events (and acks) are sent
    before states."""

    state_max: int
    event_max: int
    dropped_state: int = 0
    dropped_events: int = 0
    _state: deque[Publication] = field(default_factory=deque)
    _events: deque[Publication] = field(default_factory=deque)
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    def put_state(self, pub: Publication) -> None:
        if len(self._state) >= self.state_max:
            self._state.popleft()
            self.dropped_state += 1
        self._state.append(pub)
        self.ready.set()

    def put_event(self, pub: Publication) -> None:
        if len(self._events) >= self.event_max:
            self._events.popleft()
            self.dropped_events += 1
        self._events.append(pub)
        self.ready.set()

    def peek(self) -> Publication | None:
        """The next message to send (it stays queued until :meth:`done`)."""
        if self._events:
            return self._events[0]
        return self._state[0] if self._state else None

    def done(self, pub: Publication) -> None:
        """``pub`` (from :meth:`peek`) reached the broker: remove it if it is still queued."""
        for queue in (self._events, self._state):
            if queue and queue[0] is pub:
                queue.popleft()
                return

    def __len__(self) -> int:
        return len(self._state) + len(self._events)


def dropped_text(*, state: int, events: int, why: str) -> str:
    parts = [f"{state} state message{'s' if state != 1 else ''}"] if state else []
    if events:
        parts.append(f"{events} event{'s' if events != 1 else ''}")
    return f"dropped {' and '.join(parts)} while the broker was {why}"
