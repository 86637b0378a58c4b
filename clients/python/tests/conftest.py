"""Fixtures: a real panoptesd (``$PANOPTES_DAEMON``) on its simulated sensors in the
deterministic mode, in a domain of its own."""

import os

import pytest

import panoptes
from panoptes.testing import Daemon, find_daemon, unique_domain

# Small sensors in the deterministic test pattern: every byte and event is known
# (proto/src/pattern.rs, ported in panoptes.pattern). The CPU cost is kept low: two cores are
# shared with everything else in CI.
CONFIG = """
[daemon]
status_interval_ms = 200
stats_log_interval_s = 0
log = "warn"

[[source]]
name = "pano"
kind = "sim-panoramic"
width = 256
height = 128
fps = 30.0
pattern = "test"

[[source]]
name = "dvs"
kind = "sim-events"
width = 64
height = 48
rate_mev_s = 0.1
packet_us = 1000
pattern = "test"

[[source]]
name = "tf"
kind = "test-frames"
width = 320
height = 240
fps = 50.0
format = "gray8"

[[plugin]]
name = "dvs-hist"
kind = "histogram"
input = "dvs"
period_us = 10000

[[plugin]]
name = "dvs-ts"
kind = "timesurface"
input = "dvs"
tau_us = 20000
period_us = 10000
"""

#: What the CONFIG publishes.
SERVICES = [
    "panoptes/pano/frames",
    "panoptes/dvs/events",
    "panoptes/tf/frames",
    "panoptes/dvs-hist/frames",
    "panoptes/dvs-ts/frames",
]
EVENTS_PER_PACKET = 100  # rate_mev_s * packet_us
PACKET_US = 1000
DVS_SIZE = (64, 48)
TS_TAU_US = 20000


def daemon_binary():
    binary = find_daemon()
    if not binary or not os.path.exists(binary):
        if os.environ.get("CI") == "true":
            pytest.fail("PANOPTES_DAEMON is not set to a built panoptesd")
        pytest.skip("set PANOPTES_DAEMON to a built panoptesd (cargo build -p panoptes-daemon)")
    return binary


@pytest.fixture(scope="session")
def daemon():
    binary = daemon_binary()
    with Daemon(CONFIG, unique_domain("pyt"), binary) as d:
        d.wait_for_services(SERVICES)
        yield d


@pytest.fixture()
def client(daemon):
    with panoptes.Client(daemon.domain) as c:
        yield c


@pytest.fixture()
def fresh_daemon():
    """A daemon of its own (tests that stop and restart it)."""
    binary = daemon_binary()
    d = Daemon(CONFIG, unique_domain("pyr"), binary)
    try:
        yield d
    finally:
        d.stop()
