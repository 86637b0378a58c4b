"""Domains, the client, subscriptions, blocking receive on a WaitSet, reconnection."""

from __future__ import annotations

import ctypes
import json
import os
import re
import time
from dataclasses import dataclass
from typing import Iterable, Iterator, Sequence

import iceoryx2 as iox

from ._samples import EventPacket, Frame, ImuPacket, RawPacket, Sample, TriggerPacket
from ._types import (
    Event,
    EventPacketHeader,
    FrameHeader,
    ImuSample,
    RawPacketHeader,
    StatusHeader,
    Trigger,
)

#: The environment variable selecting the domain (as the daemon and the Rust clients).
DOMAIN_ENV = "PANOPTES_DOMAIN"
SERVICE_PREFIX = "panoptes"
STATUS_SERVICE = "panoptes/daemon/status"
STREAMS = ("frames", "events", "raw", "imu", "triggers")

_DOMAIN_RE = re.compile(r"^[A-Za-z0-9_-]{1,32}$")

# iceoryx2 warns "No config file was loaded, a config with default values will be used." on
# every config load; keep its log quiet unless IOX2_LOG_LEVEL asks for more.
iox.set_log_level_from_env_or(iox.LogLevel.Error)


class PanoptesError(Exception):
    """Base of the errors of this package."""


class InvalidDomainError(PanoptesError, ValueError):
    """A domain name that is not 1 to 32 characters of ``[A-Za-z0-9_-]``."""


class ServiceNotFoundError(PanoptesError, TimeoutError):
    """The service did not appear within the wait."""


class ServiceOpenError(PanoptesError):
    """The service exists but cannot be opened (another wire-format version, full, ...)."""


@dataclass(frozen=True)
class _Kind:
    stream: str | None
    header: type
    element: type
    sample: type
    length: str  # header field holding the element count

    @property
    def payload_type(self):
        return iox.Slice[self.element]


KINDS = {
    "frames": _Kind("frames", FrameHeader, ctypes.c_uint8, Frame, "payload_len"),
    "events": _Kind("events", EventPacketHeader, Event, EventPacket, "count"),
    "raw": _Kind("raw", RawPacketHeader, ctypes.c_uint8, RawPacket, "len"),
    "imu": _Kind("imu", EventPacketHeader, ImuSample, ImuPacket, "count"),
    "triggers": _Kind("triggers", EventPacketHeader, Trigger, TriggerPacket, "count"),
}
_STATUS_KIND = _Kind(None, StatusHeader, ctypes.c_uint8, Sample, "len")


def domain() -> str | None:
    """The domain named by ``PANOPTES_DOMAIN`` (``None`` when unset or empty)."""
    return os.environ.get(DOMAIN_ENV) or None


_env_domain = domain


def is_valid_domain(name: str) -> bool:
    return bool(_DOMAIN_RE.match(name))


def iceoryx_config(domain_name: str | None = None):
    """The iceoryx2 configuration of a domain, exactly as the Rust side builds it
    (``panoptes_client::ipc::iceoryx_config_for``): iceoryx2's global configuration (its
    defaults or the ``iceoryx2.toml`` it finds), with ``global.prefix`` = ``iox2.<domain>.``
    when a domain is given."""
    config = iox.config.global_config()
    if domain_name:
        if not is_valid_domain(domain_name):
            raise InvalidDomainError(
                f"invalid domain {domain_name!r}: 1 to 32 characters of [A-Za-z0-9_-]"
            )
        config.global_cfg.prefix = iox.FileName.new(f"iox2.{domain_name}.")
    return config


def resolve_service_name(name: str) -> tuple[str, str]:
    """``pano/frames`` or ``panoptes/pano/frames`` -> (full name, stream)."""
    full = name if name.startswith(SERVICE_PREFIX + "/") else f"{SERVICE_PREFIX}/{name}"
    parts = full.split("/")
    if len(parts) != 3 or not parts[1] or parts[2] not in STREAMS:
        raise ValueError(
            f"invalid service name {name!r}: expected [panoptes/]<node>/<{'|'.join(STREAMS)}>"
        )
    return full, parts[2]


@dataclass(frozen=True)
class ServiceInfo:
    """One panoptes data service of a domain."""

    service: str
    node: str
    stream: str
    publishers: int
    subscribers: int


@dataclass
class SeqStats:
    """Sequence statistics of one subscription."""

    received: int = 0
    lost: int = 0
    restarts: int = 0
    last_seq: int | None = None


def _duration(seconds: float):
    return iox.Duration.from_secs_f64(max(seconds, 0.0))


def _error_name(e: Exception) -> str:
    return str(e.args[0]) if e.args else type(e).__name__


_ABSENT = {"DoesNotExist", "IsMarkedForDestruction", "HangsInCreation", "ServiceInCorruptedState"}


class _Connection:
    __slots__ = ("pubsub", "event", "subscriber", "listener")

    def __init__(self, pubsub, event, subscriber, listener):
        self.pubsub = pubsub
        self.event = event
        self.subscriber = subscriber
        self.listener = listener

    def close(self):
        for port in (self.listener, self.subscriber):
            if port is not None:
                try:
                    port.delete()
                except Exception:  # noqa: BLE001
                    pass
        self.listener = self.subscriber = self.pubsub = self.event = None


class Subscription:
    """A subscriber of one panoptes service (made by :meth:`Client.subscribe`).

    It opens the service and its wake-up event service (it never creates them), waits on an
    iceoryx2 WaitSet (no busy polling) and reconnects on its own: while the service is absent
    it retries every ``retry_interval`` seconds; a connection failure drops the ports and
    re-opens them. A restarted daemon opens the same service (this subscription keeps it
    alive) and iceoryx2 connects its new publisher; the new publisher id counts as a restart,
    not as lost samples.
    """

    def __init__(self, client: Client, service: str, kind: _Kind, *, buffer_size=None,
                 wait: float | None = 5.0, retry_interval: float = 0.1, require_event=True):
        self.client = client
        self.service = service
        self.kind = kind
        self.buffer_size = buffer_size
        self.retry_interval = retry_interval
        self._require_event = require_event
        self._name = iox.ServiceName.new(service)
        self._conn: _Connection | None = None
        self._last_attempt = None
        self._waitset = iox.WaitSetBuilder.new().signal_handling_mode(
            iox.SignalHandlingMode.Disabled).create(iox.ServiceType.Ipc)
        self._guard = None
        self._tick = None
        self._last: tuple[int, int] | None = None
        self.stats = SeqStats()
        self._current: Sample | None = None
        self._closed = False
        if wait is None:
            if not self._poll_connection(force=True):
                self._attach()
            return
        deadline = time.monotonic() + wait
        while not self._poll_connection(force=True):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ServiceNotFoundError(
                    f"service {service} not found in domain {client.domain or '(default)'} "
                    f"within {wait} s"
                )
            time.sleep(min(retry_interval, remaining))

    # -- connection -------------------------------------------------------------------------

    def _poll_connection(self, force: bool = False) -> bool:
        if self._conn is not None:
            return True
        if self._closed:
            raise PanoptesError(f"subscription of {self.service} is closed")
        now = time.monotonic()
        if not force and self._last_attempt is not None and \
                now - self._last_attempt < self.retry_interval:
            return False
        self._last_attempt = now
        try:
            self._connect()
        except (iox.PublishSubscribeOpenError, iox.EventOpenError) as e:
            if _error_name(e) in _ABSENT:
                return False
            raise ServiceOpenError(f"cannot open {self.service}: {_error_name(e)}") from e
        return True

    def _connect(self) -> None:
        node = self.client.node
        pubsub = (
            node.service_builder(self._name)
            .publish_subscribe(self.kind.payload_type)
            .user_header(self.kind.header)
            .open()
        )
        try:
            event = node.service_builder(self._name).event().open()
        except iox.EventOpenError as e:
            if self._require_event or _error_name(e) != "DoesNotExist":
                raise
            event = None
        builder = pubsub.subscriber_builder()
        if self.buffer_size is not None:
            max_buffer = pubsub.static_config.subscriber_max_buffer_size
            builder = builder.buffer_size(max(1, min(int(self.buffer_size), max(max_buffer, 1))))
        try:
            subscriber = builder.create()
        except Exception as e:  # SubscriberCreateError
            raise ServiceOpenError(f"cannot subscribe to {self.service}: {_error_name(e)}") from e
        listener = event.listener_builder().create() if event is not None else None
        self._conn = _Connection(pubsub, event, subscriber, listener)
        self._attach()

    def _attach(self) -> None:
        self._detach()
        if self._conn is not None and self._conn.listener is not None:
            self._guard = self._waitset.attach_notification(self._conn.listener)
        else:
            self._tick = self._waitset.attach_interval(_duration(self.retry_interval))

    def _detach(self) -> None:
        for g in (self._guard, self._tick):
            if g is not None:
                g.delete()
        self._guard = self._tick = None

    def _disconnect(self) -> None:
        self._detach()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._attach()

    @property
    def stream(self) -> str:
        """``frames``, ``events``, ``raw``, ``imu`` or ``triggers``."""
        return self.kind.stream or "status"

    @property
    def connected(self) -> bool:
        """Whether the service is open right now."""
        return self._conn is not None

    @property
    def publishers(self) -> int:
        """Publishers registered at the service (0 when not connected)."""
        if self._conn is None:
            return 0
        return self._conn.pubsub.dynamic_config.number_of_publishers

    # -- receiving --------------------------------------------------------------------------

    def try_receive(self) -> Sample | None:
        """The next waiting sample, or ``None`` at once."""
        if not self._poll_connection():
            return None
        conn = self._conn
        try:
            raw = conn.subscriber.receive()
        except iox.ReceiveError as e:
            reason = _error_name(e)
            if "Connection" in reason or "connection" in reason:
                self._disconnect()
                return None
            raise PanoptesError(
                f"receiving from {self.service} failed: {reason} (samples still held: "
                "release them, or drop the numpy views that keep them)"
            ) from e
        if raw is None:
            return None
        return self._wrap(raw)

    def _wrap(self, raw) -> Sample:
        kind = self.kind
        header = kind.header.from_buffer_copy(
            ctypes.string_at(raw.user_header_ptr, ctypes.sizeof(kind.header))
        )
        elem = ctypes.sizeof(kind.element)
        # iceoryx2 0.10's Python Slice length is in bytes for elements larger than one byte
        # (iceoryx2 issues 1533, 1780); the sample header's element count is right, and the
        # valid length comes from our own header, bounded by the slice.
        capacity = raw.header.number_of_elements * elem
        nbytes = min(getattr(header, kind.length) * elem, capacity)
        sample = kind.sample(raw, header, self.service, raw.payload_ptr, nbytes)
        publisher = raw.header.publisher_id.value
        seq = header.seq
        st = self.stats
        st.received += 1
        st.last_seq = seq
        last = self._last
        if last is not None:
            if last[0] != publisher or seq <= last[1]:
                st.restarts += 1
                sample.after_restart = True
            elif seq > last[1] + 1:
                sample.lost_before = seq - last[1] - 1
                st.lost += sample.lost_before
        self._last = (publisher, seq)
        sample.publisher_id = publisher
        return sample

    def has_data(self) -> bool:
        conn = self._conn
        if conn is None:
            return False
        try:
            return conn.subscriber.has_samples()
        except Exception:  # noqa: BLE001 - let receive() report it
            return True

    def _drain(self) -> None:
        conn = self._conn
        if conn is not None and conn.listener is not None:
            conn.listener.try_wait()

    def receive(self, timeout: float | None = None) -> Sample | None:
        """Waits up to ``timeout`` seconds (``None``: forever) for the next sample, on this
        subscription's WaitSet (woken by the publisher's notification). ``None`` after the
        timeout. Re-opens the service transparently when it went away."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            sample = self.try_receive()
            if sample is not None:
                return sample
            remaining = 1.0 if deadline is None else deadline - time.monotonic()
            if remaining <= 0:
                return None
            # Short slices so that Ctrl-C is seen even when the wait was not interrupted,
            # and so that an absent service is retried.
            limit = 1.0 if self._conn is not None else self.retry_interval
            self._waitset.wait_and_process_with_timeout(_duration(min(remaining, limit)))
            self._drain()

    def __iter__(self) -> Iterator[Sample]:
        """Blocks for each next sample; releases the previous one when fetching the next."""
        try:
            while True:
                if self._current is not None:
                    self._current.release()
                    self._current = None
                sample = self.receive(None)
                self._current = sample
                yield sample
        finally:
            if self._current is not None:
                self._current.release()
                self._current = None

    def latest(self, timeout: float | None = 0.0) -> Sample | None:
        """Drains the queue and returns only the newest sample (waits up to ``timeout`` when
        nothing is queued)."""
        sample = self.receive(timeout)
        while sample is not None:
            newer = self.try_receive()
            if newer is None:
                break
            sample.release()
            sample = newer
        return sample

    def close(self) -> None:
        """Closes the ports (samples still held stay valid until released)."""
        if self._closed:
            return
        self._detach()
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._closed = True
        self.client._forget(self)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        state = "connected" if self.connected else "waiting for the service"
        return f"<Subscription {self.service} ({state})>"


class Client:
    """A client bound to one panoptes domain.

    ``domain`` omitted: ``PANOPTES_DOMAIN`` (iceoryx2's own configuration when unset);
    ``None``: iceoryx2's own configuration (what ``iox2`` tools see); a name: that domain.
    One iceoryx2 node per client; its subscriptions share it.

    >>> client = panoptes.Client()                       # doctest: +SKIP
    >>> with client.subscribe("pano/frames") as frames:  # doctest: +SKIP
    ...     with frames.receive(timeout=1.0) as frame:
    ...         print(frame.seq, frame.array.shape)
    """

    def __init__(self, domain: str | None = ..., *, name: str = "panoptes-python"):
        if domain is ...:
            domain = _env_domain()
        self.domain = domain or None
        self.config = iceoryx_config(self.domain)
        self.node = (
            iox.NodeBuilder.new()
            .name(iox.NodeName.new(name))
            .config(self.config)
            .signal_handling_mode(iox.SignalHandlingMode.Disabled)
            .create(iox.ServiceType.Ipc)
        )
        self._subscriptions: list[Subscription] = []

    def subscribe(self, service: str, *, buffer_size: int | None = None,
                  wait: float | None = 5.0, retry_interval: float = 0.1) -> Subscription:
        """Subscribes to ``service`` (``pano/frames`` or ``panoptes/pano/frames``).

        ``wait``: seconds to wait for the service to appear (then :class:`ServiceNotFoundError`);
        ``None`` returns at once and connects as soon as the service appears.
        ``buffer_size``: samples queued for this subscriber (clamped to the service's maximum;
        default the maximum)."""
        full, stream = resolve_service_name(service)
        sub = Subscription(self, full, KINDS[stream], buffer_size=buffer_size, wait=wait,
                           retry_interval=retry_interval)
        self._subscriptions.append(sub)
        return sub

    def _forget(self, sub: Subscription) -> None:
        if sub in self._subscriptions:
            self._subscriptions.remove(sub)

    def list_services(self) -> list[ServiceInfo]:
        """The panoptes data services of this domain, sorted by name, with the publishers and
        subscribers registered now (0 when a service cannot be opened with these types)."""
        names = set()
        for details in iox.Service.list(self.config, iox.ServiceType.Ipc):
            if details.messaging_pattern() != iox.MessagingPattern.PublishSubscribe:
                continue
            name = details.name().to_string()
            try:
                full, stream = resolve_service_name(name)
            except ValueError:
                continue
            if full == name:
                names.add((name, stream))
        out = []
        for name, stream in sorted(names):
            publishers = subscribers = 0
            kind = KINDS[stream]
            try:
                factory = (
                    self.node.service_builder(iox.ServiceName.new(name))
                    .publish_subscribe(kind.payload_type)
                    .user_header(kind.header)
                    .open()
                )
                dyn = factory.dynamic_config
                publishers, subscribers = dyn.number_of_publishers, dyn.number_of_subscribers
            except Exception:  # noqa: BLE001 - another wire version: counts unknown
                pass
            out.append(ServiceInfo(name, name.split("/")[1], stream, publishers, subscribers))
        return out

    def status(self, timeout: float = 3.0) -> dict:
        """The daemon's latest status report (``panoptes/daemon/status``, JSON) as a dict:
        version, pid, domain, uptime_s, host_ns, sources and plugins (name, kind, state,
        streams with rate_hz, drops, subscribers, ...)."""
        start = time.monotonic()
        sub = Subscription(self, STATUS_SERVICE, _STATUS_KIND, wait=timeout,
                           require_event=False, retry_interval=0.05)
        try:
            remaining = max(timeout - (time.monotonic() - start), 0.0)
            sample = sub.latest(remaining)
            if sample is None:
                raise ServiceNotFoundError(
                    f"no status report from the daemon within {timeout} s")
            with sample:
                return json.loads(sample.bytes_view().tobytes())
        finally:
            sub.close()

    def wait(self, subscriptions: Sequence[Subscription], timeout: float | None = None
             ) -> list[Subscription]:
        """Waits until at least one of ``subscriptions`` has data; see :func:`wait`."""
        return wait(subscriptions, timeout)

    def close(self) -> None:
        for sub in list(self._subscriptions):
            sub.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self):
        return f"<panoptes.Client domain={self.domain or '(default)'}>"


_mux_waitset = None


def wait(subscriptions: Iterable[Subscription], timeout: float | None = None
         ) -> list[Subscription]:
    """Waits up to ``timeout`` seconds (``None``: forever) until at least one of the
    subscriptions has data, on one WaitSet with every connected subscription's listener
    attached; returns those with data (an empty list after the timeout). Subscriptions whose
    service is gone are re-opened as needed."""
    global _mux_waitset
    subs = list(subscriptions)
    if _mux_waitset is None:
        _mux_waitset = iox.WaitSetBuilder.new().signal_handling_mode(
            iox.SignalHandlingMode.Disabled).create(iox.ServiceType.Ipc)
    ws = _mux_waitset
    deadline = None if timeout is None else time.monotonic() + timeout
    while True:
        ready = []
        poll = None
        for s in subs:
            s._poll_connection()
            if s.has_data():
                ready.append(s)
            if s._conn is None or s._conn.listener is None:
                poll = s.retry_interval if poll is None else min(poll, s.retry_interval)
        remaining = 1.0 if deadline is None else deadline - time.monotonic()
        if ready or remaining <= 0:
            return ready
        guards = []
        try:
            for s in subs:
                if s._conn is not None and s._conn.listener is not None:
                    guards.append(ws.attach_notification(s._conn.listener))
            limit = 1.0 if poll is None else poll
            ws.wait_and_process_with_timeout(_duration(min(remaining, limit)))
        finally:
            for g in guards:
                g.delete()
        for s in subs:
            s._drain()
