"""raw, imu and triggers streams (and events, frames) from the daemon's replay source, checked
against the fixtures' known contents (``$PANOPTES_FIXTURES``, default ../shared/fixtures)."""

import json
import os
import time

import numpy as np
import pytest

import panoptes
from panoptes.testing import Daemon, unique_domain

from conftest import daemon_binary

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", ".."))
FIXTURES = os.environ.get("PANOPTES_FIXTURES") or os.path.join(REPO, "..", "shared", "fixtures")


def fixture(name):
    path = os.path.join(FIXTURES, "events", name)
    if not os.path.exists(path):
        if os.environ.get("CI") == "true":
            pytest.fail(f"fixture {path} missing")
        pytest.skip(f"fixture {path} missing")
    return path


def expected(name):
    with open(fixture("expected.json")) as f:
        return json.load(f)[name]


def drain_until(subs, done, timeout=60.0):
    """Receives from ``subs`` (one WaitSet) and calls ``subs[sub](sample)`` until ``done()``."""
    deadline = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < deadline, "replay did not deliver everything in time"
        for sub in panoptes.wait(list(subs), timeout=5.0):
            while (s := sub.try_receive()) is not None:
                with s:
                    subs[sub](s)


def test_replay_aedat4_events_frames_imu_triggers():
    name = "davis346.aedat4"
    path, want = fixture(name), expected(name)
    config = f"""
[daemon]
status_interval_ms = 200
stats_log_interval_s = 0
log = "warn"

[[source]]
name = "rec"
kind = "replay"
path = {json.dumps(path)}
speed = 4.0
wait_subscribers = 1
wait_streams = ["frames", "imu", "triggers"]

[source.qos.events]
buffer = 1024
[source.qos.frames]
buffer = 128
[source.qos.imu]
buffer = 1024
[source.qos.triggers]
buffer = 1024
"""
    with Daemon(config, unique_domain("pyrep"), daemon_binary()) as d, \
            panoptes.Client(d.domain) as client:
        names = ["rec/events", "rec/frames", "rec/imu", "rec/triggers"]
        evs, frames, imu, trig = (client.subscribe(n, wait=30) for n in names)
        got = {"events": [], "frames": 0, "imu": [], "triggers": []}

        def on_events(p):
            got["events"].append(p.events.copy())

        def on_frame(f):
            a = f.array
            assert a.shape == (260, 346) and a.dtype == np.uint8
            assert f.pixel_format_name == "gray8"
            got["frames"] += 1
            del a

        def on_imu(p):
            assert p.samples.dtype == panoptes.IMU_DTYPE and len(p.samples) == p.count
            got["imu"].append(p.samples.copy())

        def on_triggers(p):
            got["triggers"].append(p.triggers.copy())

        def count(key):
            return sum(len(x) for x in got[key])

        drain_until(
            {evs: on_events, frames: on_frame, imu: on_imu, trig: on_triggers},
            lambda: count("events") >= want["count"] and got["frames"] >= want["frames"]
            and count("imu") >= want["imu_samples"] and count("triggers") >= want["triggers"],
        )
        ev = np.concatenate(got["events"])
        assert len(ev) == want["count"]
        assert (int(ev["t"][0]), int(ev["t"][-1])) == (want["t_first"], want["t_last"])
        assert int((ev["t"] - ev["t"][0]).sum()) == want["sum_dt"]
        assert int(ev["x"].sum(dtype=np.int64)) == want["sum_x"]
        assert int(ev["y"].sum(dtype=np.int64)) == want["sum_y"]
        assert int(ev["p"].sum(dtype=np.int64)) == want["on_count"]
        assert got["frames"] == want["frames"]
        samples = np.concatenate(got["imu"])
        assert len(samples) == want["imu_samples"]
        assert np.all(np.diff(samples["t_us"]) >= 0)
        # The DAVIS IMU at rest-ish: gravity is about 1 g.
        g = np.linalg.norm(samples["accel_g"], axis=1)
        assert 0.5 < float(np.median(g)) < 1.5
        triggers = np.concatenate(got["triggers"])
        assert len(triggers) == want["triggers"] and np.all(np.diff(triggers["t_us"]) >= 0)
        assert set(np.unique(triggers["value"])) <= {0, 1}
        for s in (evs, frames, imu, trig):
            assert s.stats.lost == 0, s


def raw_header_len(data: bytes) -> int:
    at = 0
    while data[at:].startswith(b"% "):
        n = data.find(b"\n", at)
        if n < 0:
            return len(data)
        at = n + 1
    return at


def test_replay_raw_words():
    name = "moving_edges_evt3.raw"
    path = fixture(name)
    with open(path, "rb") as f:
        data = f.read()
    words = data[raw_header_len(data):]
    config = f"""
[daemon]
stats_log_interval_s = 0
log = "warn"

[[source]]
name = "rec"
kind = "replay"
path = {json.dumps(path)}
speed = 8.0
wait_streams = ["raw"]

[source.qos.raw]
buffer = 1024
"""
    with Daemon(config, unique_domain("pyraw"), daemon_binary()) as d, \
            panoptes.Client(d.domain) as client:
        raw = client.subscribe("rec/raw", wait=30)
        chunks = []
        total = 0
        deadline = time.monotonic() + 60
        while total < len(words):
            assert time.monotonic() < deadline, f"{total} of {len(words)} bytes"
            p = raw.receive(5.0)
            if p is None:
                continue
            with p:
                assert p.format_name == "evt3" and (p.width, p.height) == (1280, 720)
                w = p.words
                assert w.dtype == np.dtype("<u2") and w.nbytes == p.len
                chunks.append(p.data.tobytes())
                total += p.len
                del w
        assert raw.stats.lost == 0
        assert b"".join(chunks) == words
