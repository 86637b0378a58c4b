"""The deterministic test pattern (``proto/src/pattern.rs``) in numpy, to check payloads of
sources running with ``pattern = "test"`` byte for byte."""

from __future__ import annotations

import numpy as np

from ._types import EVENT_DTYPE

_M64 = (1 << 64) - 1


def frame_bytes(seq: int, n: int, start: int = 0) -> np.ndarray:
    """Bytes ``start .. start + n`` of frame ``seq``: ``(seq*31 ^ i ^ (i >> 8)*7) as u8``."""
    i = np.arange(start, start + n, dtype=np.uint64)
    s = np.uint64((seq * 31) & _M64)
    return ((s ^ i ^ ((i >> np.uint64(8)) * np.uint64(7))) & np.uint64(0xFF)).astype(np.uint8)


def check_frame(seq: int, data) -> int | None:
    """The first index where ``data`` (1-D bytes) differs from frame ``seq``, ``None`` when it
    matches."""
    data = np.asarray(data).reshape(-1)
    bad = np.flatnonzero(data != frame_bytes(seq, data.size))
    return int(bad[0]) if bad.size else None


def packet_event_count(seq: int, per_packet: int) -> int:
    """Events in packet ``seq`` for a nominal ``per_packet`` count."""
    per_packet = max(per_packet, 1)
    spread = per_packet // 2
    if spread == 0:
        return per_packet
    return max(per_packet - spread // 2 + ((seq * 2_654_435_761) & _M64) % spread, 1)


def events(seq: int, count: int, period_us: int, width: int, height: int) -> np.ndarray:
    """The ``count`` events of packet ``seq`` (structured array of :data:`EVENT_DTYPE`)."""
    k = np.arange(count, dtype=np.int64)
    w, h = max(width, 1), max(height, 1)
    out = np.zeros(count, dtype=EVENT_DTYPE)
    dt = (k * period_us) // count if count else k * 0
    out["t"] = seq * period_us + dt
    out["x"] = (((seq * 17) & _M64) + k * 7) % w
    out["y"] = (((seq * 5) & _M64) + k * 3) % h
    out["p"] = (seq + k) & 1
    return out


def check_events(seq: int, evs, period_us: int, width: int, height: int) -> int | None:
    """The first index where ``evs`` differ from packet ``seq``'s pattern, ``None`` when they
    match."""
    evs = np.asarray(evs)
    want = events(seq, len(evs), period_us, width, height)
    bad = np.zeros(len(evs), dtype=bool)
    for f in ("t", "x", "y", "p"):
        bad |= evs[f] != want[f]
    idx = np.flatnonzero(bad)
    return int(idx[0]) if idx.size else None
