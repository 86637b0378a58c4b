"""Helpers for tests and benchmarks: run a ``panoptesd`` in a domain of its own."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
import uuid

from ._client import Client


def unique_domain(prefix: str = "py") -> str:
    """A fresh domain name (``<prefix>-<pid>-<random>``), at most 32 characters."""
    return f"{prefix}-{os.getpid()}-{uuid.uuid4().hex[:8]}"[:32]


def find_daemon() -> str | None:
    """``$PANOPTES_DAEMON``, else ``panoptesd`` on ``PATH``."""
    return os.environ.get("PANOPTES_DAEMON") or shutil.which("panoptesd")


class Daemon:
    """A ``panoptesd`` process running ``config`` (TOML text) in ``domain``.

    >>> with Daemon(CONFIG, domain) as d:      # doctest: +SKIP
    ...     d.wait_for_services(["panoptes/pano/frames"])
    """

    def __init__(self, config: str, domain: str, binary: str | None = None,
                 log_path: str | None = None):
        self.binary = binary or find_daemon()
        if not self.binary:
            raise FileNotFoundError("no panoptesd: set PANOPTES_DAEMON")
        self.domain = domain
        self._dir = tempfile.mkdtemp(prefix="panoptes-py-")
        self.config_path = os.path.join(self._dir, "panoptes.toml")
        with open(self.config_path, "w") as f:
            f.write(config)
        self.log_path = log_path or os.path.join(self._dir, "panoptesd.log")
        self.proc: subprocess.Popen | None = None

    def start(self) -> Daemon:
        env = dict(os.environ, PANOPTES_DOMAIN=self.domain)
        env.pop("NOTIFY_SOCKET", None)
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(
            [self.binary, "--config", self.config_path],
            env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )
        log.close()
        return self

    def stop(self, timeout: float = 20.0) -> int | None:
        """SIGTERM, then wait (SIGKILL after ``timeout``); returns the exit status."""
        proc, self.proc = self.proc, None
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                return proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                return proc.wait()
        return proc.returncode

    def kill(self) -> None:
        """SIGKILL (a crash: nothing is cleaned up by the daemon)."""
        proc, self.proc = self.proc, None
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()

    def log(self) -> str:
        try:
            with open(self.log_path, errors="replace") as f:
                return f.read()
        except OSError:
            return ""

    def wait_for_services(self, services, timeout: float = 30.0, client: Client | None = None):
        """Waits until every service in ``services`` has a publisher."""
        own = client is None
        client = client or Client(self.domain)
        try:
            deadline = time.monotonic() + timeout
            want = set(services)
            while True:
                if self.proc is not None and self.proc.poll() is not None:
                    raise RuntimeError(
                        f"panoptesd exited with {self.proc.returncode}:\n{self.log()[-4000:]}")
                have = {s.service for s in client.list_services() if s.publishers > 0}
                if want <= have:
                    return
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"services {sorted(want - have)} did not appear within {timeout} s; "
                        f"log:\n{self.log()[-4000:]}")
                time.sleep(0.1)
        finally:
            if own:
                client.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
        shutil.rmtree(self._dir, ignore_errors=True)
        return False
