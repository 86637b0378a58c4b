"""panoptes: the daemon's camera frames and event packets as zero-copy numpy views.

>>> import panoptes
>>> client = panoptes.Client()                # PANOPTES_DOMAIN honoured    # doctest: +SKIP
>>> [s.service for s in client.list_services()]                          # doctest: +SKIP
['panoptes/dvs/events', 'panoptes/pano/frames', ...]
>>> frames = client.subscribe("pano/frames")                             # doctest: +SKIP
>>> with frames.receive(timeout=1.0) as f:    # a view into shared memory  # doctest: +SKIP
...     print(f.seq, f.host_ns, f.array.shape)   # (1920, 3840, 3) uint8
"""

from . import pattern
from ._sched import get_sched, parse_sched, set_cpus, set_sched
from ._client import (
    DOMAIN_ENV,
    STATUS_SERVICE,
    Client,
    InvalidDomainError,
    PanoptesError,
    ServiceInfo,
    ServiceNotFoundError,
    ServiceOpenError,
    SeqStats,
    Subscription,
    domain,
    iceoryx_config,
    is_valid_domain,
    resolve_service_name,
    wait,
)
from ._samples import (
    EventPacket,
    Frame,
    ImuPacket,
    RawPacket,
    Sample,
    SampleArray,
    SampleReleasedError,
    TriggerPacket,
)
from ._types import (
    EVENT_DTYPE,
    IMU_DTYPE,
    TRIGGER_DTYPE,
    WIRE_TYPES,
    Event,
    EventPacketHeader,
    Flags,
    FrameHeader,
    ImuSample,
    PixelFormat,
    RawFormat,
    RawPacketHeader,
    StatusHeader,
    Trigger,
    layout_of,
)

__version__ = "0.1.0"

__all__ = [
    "DOMAIN_ENV", "STATUS_SERVICE", "Client", "InvalidDomainError", "PanoptesError",
    "ServiceInfo", "ServiceNotFoundError", "ServiceOpenError", "SeqStats", "Subscription",
    "domain", "iceoryx_config", "is_valid_domain", "resolve_service_name", "wait",
    "EventPacket", "Frame", "ImuPacket", "RawPacket", "Sample", "SampleArray",
    "SampleReleasedError", "TriggerPacket", "EVENT_DTYPE", "IMU_DTYPE", "TRIGGER_DTYPE",
    "WIRE_TYPES", "Event", "EventPacketHeader", "Flags", "FrameHeader", "ImuSample",
    "PixelFormat", "RawFormat", "RawPacketHeader", "StatusHeader", "Trigger", "layout_of",
    "pattern", "get_sched", "parse_sched", "set_cpus", "set_sched",
]
