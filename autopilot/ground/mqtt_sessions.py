"""The MQTT bridge's broker side: one MQTT connection per status topic, each the owner of its
last will, so that every status reads ``offline`` however the bridge ends (see
:mod:`autopilot.ground.bridge`): the *bridge session* (will ``bridge/status``; it publishes the
outbox and receives commands) and one *presence session* per vessel (will
``vessel/<sysid>/status``). Each reconnects on its own after a failure, with exponential
backoff and full jitter (:func:`reconnect_delay_s`). aiomqtt is imported only here, inside the
sessions: the rest of fleetpilot never needs a broker.

Times are wall-clock (monotonic) seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import random
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

from autopilot.ground.mqtt_topics import OFFLINE, ONLINE, Topics, event_payload, to_json
from autopilot.ground.outbox import Outbox, dropped_text

if TYPE_CHECKING:
    import aiomqtt

    from autopilot.ground.bridge import BridgeParams

LOG = logging.getLogger("fleetpilot.bridge")

#: (command_id, ok, result, error) -> None: acknowledge a shore command
AckSender = Callable[..., None]

def reconnect_delay_s(attempt: int, *, min_s: float, max_s: float, rng: random.Random) -> float:
    """Exponential backoff with full jitter (M. Brooker, "Exponential Backoff And Jitter", AWS
    Architecture Blog, 2015): uniform in [0, min(max_s, min_s * 2**attempt)], seconds;
    ``attempt`` counts the failures since the last good connection, from 0."""
    ceiling_s = min(max_s, min_s * 2.0 ** min(attempt, 60))
    return rng.uniform(0.0, ceiling_s)


async def wait_for(event: asyncio.Event, timeout_s: float) -> bool:
    """Wait for ``event`` at most ``timeout_s``; True if it is set."""
    try:
        async with asyncio.timeout(timeout_s):
            await event.wait()
        return True
    except TimeoutError:
        return event.is_set()


class MqttSessions:
    """The bridge's sessions with the broker ``host:port``, until ``stopping`` is set: what they
    publish comes from ``outbox`` and ``statuses`` (sysid -> online/offline, kept by the MAVLink
    side), commands received go to ``inbox`` (refused at once through ``ack`` when it is full or
    the command retained)."""

    def __init__(self, *, host: str, port: int, params: BridgeParams, topics: Topics, outbox: Outbox,
                 statuses: dict[int, str], inbox: asyncio.Queue[bytes], stopping: asyncio.Event,
                 ack: AckSender) -> None:
        self.host, self.port = host, port
        self.params = params
        self.topics = topics
        self.outbox = outbox
        self.statuses = statuses
        self.inbox = inbox
        self.stopping = stopping
        self.ack = ack
        self._rng = random.Random()
        #: (state, events) dropped and reported since the bridge started
        self._dropped_totals = (0, 0)

    async def run(self) -> None:
        """The bridge session, and one presence session per vessel as vessels become known;
        returns when every session has finished after ``stop``."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._session(role="bridge", will_topic=self.topics.bridge_status,
                                         work=self._bridge_work), name="mqtt-bridge")
            started: set[int] = set()
            while not self.stopping.is_set():
                for sysid in list(self.statuses):
                    if sysid not in started:
                        started.add(sysid)
                        tg.create_task(self._session(
                            role=f"vessel-{sysid}", will_topic=self.topics.status(sysid),
                            work=lambda client, sysid=sysid: self._presence_work(client, sysid)),
                            name=f"mqtt-vessel-{sysid}")
                await wait_for(self.stopping, self.params.poll_s)

    async def _session(self, *, role: str, will_topic: str,
                       work: Callable[["aiomqtt.Client"], Awaitable[None]]) -> None:
        """One MQTT connection whose will is ``will_topic`` = offline (retained): connect, run
        ``work`` until stop, publish ``offline`` and disconnect cleanly; after a failure or a lost
        connection, wait :func:`reconnect_delay_s` and connect again."""
        import aiomqtt

        p = self.params
        identifier = f"fleetpilot-bridge-{self.topics.fleet}-{os.getpid()}-{role}"
        attempt = 0
        while not self.stopping.is_set():
            client = aiomqtt.Client(self.host, self.port, identifier=identifier,
                                    will=aiomqtt.Will(will_topic, OFFLINE, qos=1, retain=True),
                                    keepalive=p.mqtt_keepalive_s, timeout=p.mqtt_timeout_s)
            try:
                async with client:
                    if role == "bridge":
                        LOG.info("connected to the broker %s:%d%s", self.host, self.port,
                                 f" after {attempt} failed attempt(s)" if attempt else "")
                    attempt = 0
                    await work(client)
                    await client.publish(will_topic, OFFLINE, qos=1, retain=True, timeout=p.mqtt_timeout_s)
                return
            except* aiomqtt.MqttError as group:
                reason = "; ".join(str(e) for e in group.exceptions)
            delay_s = reconnect_delay_s(attempt, min_s=p.reconnect_min_s, max_s=p.reconnect_max_s, rng=self._rng)
            if attempt == 0 or delay_s >= 1.0:
                # one voice for the broker: the presence sessions fail and retry alike, quietly
                level = logging.WARNING if role == "bridge" else logging.DEBUG
                LOG.log(level, "%s: broker %s:%d unavailable (%s); retrying in %.1f s", role,
                        self.host, self.port, reason, delay_s)
            attempt += 1
            await wait_for(self.stopping, delay_s)

    async def _bridge_work(self, client: "aiomqtt.Client") -> None:
        """The bridge session: ``bridge/status`` online, subscribe to commands, then send the
        outbox (events first) and report what was dropped, until stop; then flush."""
        p = self.params
        await client.publish(self.topics.bridge_status, ONLINE, qos=1, retain=True, timeout=p.mqtt_timeout_s)
        await client.subscribe(self.topics.cmd, qos=1, timeout=p.mqtt_timeout_s)
        async with asyncio.TaskGroup() as tg:
            receiver = tg.create_task(self._receive_commands(client), name="mqtt-commands")
            why = "away"
            while True:
                await self._report_dropped(client, why=why)
                why = "slow"
                pub = self.outbox.peek()
                if pub is None:
                    if self.stopping.is_set():
                        break
                    self.outbox.ready.clear()
                    await wait_for(self.outbox.ready, p.poll_s)
                    continue
                await client.publish(pub.topic, pub.payload, qos=pub.qos, retain=pub.retain, timeout=p.mqtt_timeout_s)
                self.outbox.done(pub)
            receiver.cancel()

    async def _report_dropped(self, client: "aiomqtt.Client", *, why: str) -> None:
        state, events = self.outbox.dropped_state, self.outbox.dropped_events
        if not (state or events):
            return
        text = dropped_text(state=state, events=events, why=why)
        LOG.warning(text)
        payload = event_payload(t_s=None, sysid=None, kind="bridge_dropped", text=text,
                                state_dropped=state, events_dropped=events)
        await client.publish(self.topics.events, to_json(payload), qos=1, timeout=self.params.mqtt_timeout_s)
        self.outbox.dropped_state -= state
        self.outbox.dropped_events -= events
        self._dropped_totals = (self._dropped_totals[0] + state, self._dropped_totals[1] + events)
        totals = {"state_dropped_total": self._dropped_totals[0], "events_dropped_total": self._dropped_totals[1],
                  "text": text}
        await client.publish(self.topics.bridge_dropped, to_json(totals), qos=1, retain=True,
                             timeout=self.params.mqtt_timeout_s)

    async def _receive_commands(self, client: "aiomqtt.Client") -> None:
        async for message in client.messages:
            if not message.topic.matches(self.topics.cmd):
                continue
            payload = message.payload
            raw = bytes(payload) if isinstance(payload, (bytes, bytearray)) else str(payload or "").encode()
            if message.retain:
                self.ack(command_id=_id_of(raw), ok=False, result=None,
                          error="a retained command is ignored: publish commands without the retain flag")
                continue
            try:
                self.inbox.put_nowait(raw)
            except asyncio.QueueFull:
                self.ack(command_id=_id_of(raw), ok=False, result=None,
                          error=f"the bridge is busy ({self.params.command_queue_max} commands waiting)")

    async def _presence_work(self, client: "aiomqtt.Client", sysid: int) -> None:
        """A presence session: publish the vessel's status (retained) whenever it changes, and
        notice at once when the broker goes away (so that it is published again after)."""
        async with asyncio.TaskGroup() as tg:
            watcher = tg.create_task(_until_disconnected(client), name=f"mqtt-watch-{sysid}")
            published = None
            while not self.stopping.is_set():
                status = self.statuses.get(sysid, OFFLINE)
                if status != published:
                    await client.publish(self.topics.status(sysid), status, qos=1, retain=True,
                                         timeout=self.params.mqtt_timeout_s)
                    published = status
                await wait_for(self.stopping, self.params.poll_s)
            watcher.cancel()


async def _until_disconnected(client: "aiomqtt.Client") -> None:
    """Returns never; raises aiomqtt.MqttError when the connection is lost (a client with no
    subscription gets no messages, so this only waits)."""
    async for _ in client.messages:
        pass


def _id_of(raw: bytes) -> Any:
    with contextlib.suppress(ValueError, UnicodeDecodeError):  # not JSON: the ack's id is null
        data = json.loads(raw.decode("utf-8"))
        if isinstance(data, dict):
            return data.get("id")
    return None
