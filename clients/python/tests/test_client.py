"""The Python client against a real panoptesd on its simulated sensors (deterministic mode)."""

import gc
import importlib.util
import os
import time

import numpy as np
import pytest

import panoptes
from panoptes import pattern
from panoptes.testing import unique_domain

from conftest import DVS_SIZE, EVENTS_PER_PACKET, PACKET_US, SERVICES, TS_TAU_US

HERE = os.path.dirname(os.path.abspath(__file__))


def shm_mapping(address):
    """The /proc/self/maps path of the mapping holding ``address``."""
    with open("/proc/self/maps") as f:
        for line in f:
            parts = line.split()
            lo, hi = (int(v, 16) for v in parts[0].split("-"))
            if lo <= address < hi:
                return parts[5] if len(parts) > 5 else ""
    return None


def data_address(arr):
    return arr.__array_interface__["data"][0]


def assert_zero_copy(sample, arr, domain):
    """The array's data lies inside the sample's payload, in the domain's shared memory."""
    start, n = sample.payload_address, sample.payload_nbytes
    lo = data_address(arr)
    assert start <= lo < start + max(n, 1)
    path = shm_mapping(lo)
    assert path is not None and path.startswith(f"/dev/shm/iox2.{domain}."), path
    assert not arr.flags.owndata and not arr.flags.writeable


def receive(sub, timeout=10.0):
    sample = sub.receive(timeout)
    assert sample is not None, f"nothing from {sub.service} within {timeout} s"
    return sample


# -- domains, discovery, status ------------------------------------------------------------


def test_domain_config(monkeypatch):
    config = panoptes.iceoryx_config("unit-1")
    assert config.global_cfg.prefix.to_string() == "iox2.unit-1."
    with pytest.raises(panoptes.InvalidDomainError):
        panoptes.iceoryx_config("a.b")
    with pytest.raises(panoptes.InvalidDomainError):
        panoptes.iceoryx_config("x" * 33)
    monkeypatch.setenv("PANOPTES_DOMAIN", "env-domain")
    assert panoptes.domain() == "env-domain"
    with panoptes.Client() as c:
        assert c.domain == "env-domain"
        assert c.config.global_cfg.prefix.to_string() == "iox2.env-domain."
        assert c.list_services() == []
    monkeypatch.delenv("PANOPTES_DOMAIN")
    assert panoptes.iceoryx_config(None).global_cfg.prefix.to_string() == "iox2_"


def test_list_services(client, daemon):
    services = {s.service: s for s in client.list_services()}
    assert set(SERVICES) <= set(services)
    for name in SERVICES:
        info = services[name]
        assert info.publishers == 1
        assert info.node == name.split("/")[1] and info.stream == name.split("/")[2]
    # Another domain sees none of them.
    with panoptes.Client(unique_domain("other")) as other:
        assert other.list_services() == []


def test_status(client):
    report = client.status(timeout=5.0)
    assert report["domain"] == client.domain
    sources = {s["name"]: s for s in report["sources"]}
    plugins = {p["name"]: p for p in report["plugins"]}
    assert set(sources) == {"pano", "dvs", "tf"}
    assert set(plugins) == {"dvs-hist", "dvs-ts"}
    streams = {s["service"] for n in report["sources"] + report["plugins"] for s in n["streams"]}
    assert set(SERVICES) <= streams


def test_missing_service_times_out(client):
    t = time.monotonic()
    with pytest.raises(panoptes.ServiceNotFoundError):
        client.subscribe("nope/frames", wait=0.3)
    assert time.monotonic() - t < 3
    with pytest.raises(ValueError):
        client.subscribe("pano/pictures")


# -- values in the deterministic mode, zero copy ------------------------------------------


def test_frames_pattern_and_zero_copy(client, daemon):
    with client.subscribe("pano/frames") as sub:
        seqs = []
        for _ in range(5):
            with receive(sub) as f:
                assert (f.width, f.height, f.stride) == (256, 128, 768)
                assert f.pixel_format == panoptes.PixelFormat.RGB8
                assert f.flags & panoptes.Flags.TEST_PATTERN
                assert f.payload_len == 256 * 128 * 3
                a = f.array
                assert a.shape == (128, 256, 3) and a.dtype == np.uint8
                assert pattern.check_frame(f.seq, f.data) is None
                # The shaped view is the same bytes in row-major order.
                assert np.array_equal(a.reshape(-1), pattern.frame_bytes(f.seq, a.size))
                assert_zero_copy(f, a, daemon.domain)
                assert_zero_copy(f, f.data, daemon.domain)
                now = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
                assert 0 < now - f.host_ns < 5e9
                seqs.append(f.seq)
                del a
        assert seqs == sorted(seqs) and len(set(seqs)) == 5


def test_gray8_test_frames(client, daemon):
    with client.subscribe("tf/frames") as sub:
        with receive(sub) as f:
            a = f.array
            assert a.shape == (240, 320) and a.dtype == np.uint8
            assert pattern.check_frame(f.seq, a) is None
            assert_zero_copy(f, a, daemon.domain)
            del a


def test_events_pattern_and_zero_copy(client, daemon):
    w, h = DVS_SIZE
    with client.subscribe("dvs/events") as sub:
        checked = 0
        while checked < 50:
            with receive(sub) as p:
                ev = p.events
                assert ev.dtype == panoptes.EVENT_DTYPE and ev.dtype.itemsize == 16
                assert len(ev) == p.count == len(p)
                assert p.count == pattern.packet_event_count(p.seq, EVENTS_PER_PACKET)
                assert pattern.check_events(p.seq, ev, PACKET_US, w, h) is None
                assert (p.width, p.height) == (w, h)
                assert (ev["t"][0], ev["t"][-1]) == (p.t_first_us, p.t_last_us)
                assert p.flags & panoptes.Flags.TEST_PATTERN
                assert_zero_copy(p, ev, daemon.domain)
                assert_zero_copy(p, ev["x"], daemon.domain)
                checked += 1
                del ev
        assert sub.stats.received == 50 and sub.stats.lost == 0


def collect_events_and(client, service, n_frames):
    """Events and ``n_frames`` frames of ``service`` whose windows the events fully cover
    (two services at once, on one WaitSet)."""
    events, frames = [], []
    first_t = None
    with client.subscribe("dvs/events") as evs, client.subscribe(service) as out:
        # Frames keep history 1: skip the one that may predate our events.
        deadline = time.monotonic() + 30
        while len(frames) < n_frames:
            assert time.monotonic() < deadline, "timed out"
            ready = panoptes.wait([evs, out], timeout=5.0)
            assert ready, "no data on either service"
            if evs in ready:
                while (p := evs.try_receive()) is not None:
                    with p:
                        if first_t is None:
                            first_t = int(p.seq) * PACKET_US
                        events.append(p.events.copy())
            if out in ready:
                while (f := out.try_receive()) is not None:
                    with f:
                        if first_t is not None and f.t_us >= first_t:
                            frames.append((f.t_us, f.t_end_us, f.planes, f.pixel_format,
                                           f.array.copy()))
        # The last frame's window may close before its last packet arrived here.
        t_end = max(fr[1] for fr in frames)
        while sum(len(e) for e in events) == 0 or events[-1]["t"][-1] < t_end:
            with receive(evs) as p:
                events.append(p.events.copy())
        assert evs.stats.lost == 0
    return np.concatenate(events), frames


def test_histogram_planes_match_the_events(client):
    w, h = DVS_SIZE
    events, frames = collect_events_and(client, "dvs-hist/frames", 4)
    for t0, t1, planes, fmt, hist in frames:
        assert fmt == panoptes.PixelFormat.U16 and planes == 2
        assert hist.shape == (2, h, w) and hist.dtype == np.dtype("<u2")
        win = events[(events["t"] >= t0) & (events["t"] < t1)]
        want = np.zeros((2, h, w), np.uint16)
        np.add.at(want, (win["p"], win["y"], win["x"]), 1)
        assert np.array_equal(hist, want), (t0, t1)
        assert hist.sum() == len(win) > 0


def test_time_surface_matches_numpy(client):
    spec = importlib.util.spec_from_file_location(
        "time_surface", os.path.join(HERE, "..", "examples", "time_surface.py"))
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    w, h = DVS_SIZE
    events, frames = collect_events_and(client, "dvs-ts/frames", 3)
    t_start = events["t"][0]
    for t0, t1, planes, fmt, surface in frames:
        assert fmt == panoptes.PixelFormat.F32 and planes == 2
        assert surface.shape == (2, h, w) and surface.dtype == np.float32
        ours = example.TimeSurface(w, h)
        ours.add(events[events["t"] < t1])
        want = ours.render(t1, TS_TAU_US)
        # Only pixels whose last event we saw are known exactly (earlier ones predate us).
        seen = ours.last_t > np.iinfo(np.int64).min
        assert seen.any()
        assert np.allclose(surface[seen], want[seen], rtol=1e-4, atol=1e-6), (t0, t1)
        assert t_start <= t0


# -- release semantics ---------------------------------------------------------------------


def test_release_semantics(client):
    with client.subscribe("pano/frames") as sub:
        f = receive(sub)
        a = f.array
        part = a[10:20, 5]
        escaped = np.asarray(a)  # a plain ndarray: not checked, but keeps the memory pinned
        seq = f.seq
        assert isinstance(a, panoptes.SampleArray) and isinstance(part, panoptes.SampleArray)
        assert not f.released
        f.release()
        f.release()  # idempotent
        assert f.released and a.released
        assert f.seq == seq and f.header.width == 256  # header fields were copied
        for use in (lambda: f.array, lambda: f.data, lambda: f.payload_address,
                    lambda: a[0, 0], lambda: a.sum(), lambda: np.mean(a), lambda: a + 1,
                    lambda: part[0], lambda: part.copy(), lambda: a.tobytes(), lambda: str(a),
                    lambda: np.array_equal(a, a), lambda: a.astype(np.float32)):
            with pytest.raises(panoptes.SampleReleasedError):
                use()
        assert "released" in repr(a)
        # The escaped view still reads the frame it was taken from: its chunk is not handed
        # back to the publisher while a view exists, however many frames pass meanwhile.
        for _ in range(6):
            receive(sub).release()
        assert pattern.check_frame(seq, escaped) is None


def test_context_manager_and_iterator(client):
    with client.subscribe("tf/frames") as sub:
        with receive(sub) as f:
            copy = f.array.copy()
            seq = f.seq
        assert f.released
        assert isinstance(copy, np.ndarray) and not isinstance(copy, panoptes.SampleArray)
        assert pattern.check_frame(seq, copy) is None  # copies outlive the sample
        got = []
        for frame in sub:
            got.append(frame)
            assert not frame.released
            if len(got) == 3:
                break
        assert all(fr.released for fr in got)  # each released when the next was fetched


def test_views_keep_chunks_until_dropped(client):
    """A chunk returns to the publisher when the sample is released and its last view goes;
    a subscriber holding its maximum of samples cannot receive more until then."""
    with client.subscribe("dvs/events") as sub:
        max_borrowed = sub._conn.pubsub.static_config.subscriber_max_borrowed_samples
        views = []
        for _ in range(max_borrowed):
            with receive(sub) as p:
                views.append(np.asarray(p.events))  # outlives the release
        time.sleep(0.05)
        with pytest.raises(panoptes.PanoptesError, match="samples still held"):
            sub.receive(1.0)
        views.clear()
        gc.collect()
        with receive(sub) as p:
            assert len(p.events) == p.count


# -- several services, reconnection -------------------------------------------------------


def test_wait_on_several_services(client):
    subs = [client.subscribe(s) for s in ("pano/frames", "dvs/events", "tf/frames")]
    seen = set()
    deadline = time.monotonic() + 20
    while len(seen) < 3 and time.monotonic() < deadline:
        for s in panoptes.wait(subs, timeout=2.0):
            sample = s.try_receive()
            if sample is not None:
                seen.add(s.service)
                sample.release()
    assert seen == {"panoptes/pano/frames", "panoptes/dvs/events", "panoptes/tf/frames"}
    # A timeout returns an empty list.
    for s in subs:
        while (x := s.try_receive()) is not None:
            x.release()
    for s in subs:
        s.close()


def test_receive_timeout_blocks_without_data(client):
    with client.subscribe("tf/frames") as sub:
        while (x := sub.try_receive()) is not None:
            x.release()
        t = time.monotonic()
        sample = sub.receive(timeout=0.001)
        assert time.monotonic() - t < 0.5
        if sample is not None:
            sample.release()


def test_reconnects_after_daemon_restart(fresh_daemon):
    d = fresh_daemon
    with panoptes.Client(d.domain) as client:
        # Subscribed before the daemon exists: connects when the service appears.
        sub = client.subscribe("tf/frames", wait=None)
        assert not sub.connected and sub.receive(0.2) is None
        d.start()
        with receive(sub, 30) as f:
            assert pattern.check_frame(f.seq, f.array) is None
        pid1 = client.status()["pid"]
        assert d.stop() == 0
        # Drain what the first daemon left queued.
        while (x := sub.receive(0.3)) is not None:
            x.release()
        d.start()
        deadline = time.monotonic() + 30
        while True:
            f = receive(sub, 30)
            with f:
                assert pattern.check_frame(f.seq, f.array) is None
                if f.after_restart or sub.stats.restarts:
                    break
            assert time.monotonic() < deadline, "no frame of the restarted daemon"
        assert sub.stats.restarts >= 1
        assert client.status()["pid"] != pid1
        # And it keeps receiving from the new daemon.
        for _ in range(3):
            with receive(sub) as f:
                assert pattern.check_frame(f.seq, f.array) is None
        sub.close()


def test_reconnects_after_daemon_crash(fresh_daemon):
    """SIGKILL: the daemon cleans nothing up; the next one does (dead-node cleanup)."""
    d = fresh_daemon.start()
    d.wait_for_services(SERVICES)
    with panoptes.Client(d.domain) as client:
        subs = [client.subscribe("tf/frames"), client.subscribe("dvs/events")]
        for s in subs:
            receive(s).release()
        d.kill()
        for s in subs:
            while (x := s.receive(0.3)) is not None:
                x.release()
        d.start()
        w, h = DVS_SIZE
        pending = set(subs)
        deadline = time.monotonic() + 30
        while pending:
            assert time.monotonic() < deadline, f"no data after the crash on {pending}"
            for s in panoptes.wait(list(pending), timeout=5.0):
                x = s.try_receive()
                if x is None:
                    continue
                with x:
                    if s.stream == "frames":
                        assert pattern.check_frame(x.seq, x.data) is None
                    else:
                        assert pattern.check_events(x.seq, x.events, PACKET_US, w, h) is None
                    if s.stats.restarts:
                        pending.discard(s)
