"""Scheduling policy and CPU placement of the calling thread, spelled as the daemon's
configuration and ``panoptes_client::sched`` spell them.

>>> import panoptes
>>> panoptes.parse_sched("fifo:50")
('fifo', 50)
>>> panoptes.set_sched("fifo:50")   # on the thread that receives   # doctest: +SKIP
>>> panoptes.set_cpus([1])                                          # doctest: +SKIP

Real-time policies (``fifo:N``, ``rr:N``) need ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` of at
least N; without them :func:`set_sched` raises ``PermissionError`` and the thread keeps its
policy. Linux only.
"""

import os
import threading

SCHED_SYNTAX = ('"fifo:N" or "rr:N" (N 1..=99), "other", "nice:N" (N -20..=19), "batch" '
                'or "idle"')


def parse_sched(policy):
    """``"fifo:50"`` -> ``("fifo", 50)``; ``"batch"`` -> ``("batch", None)``. Raises
    ``ValueError`` with the same reasons as the daemon."""
    text = policy.strip()
    name, sep, number = text.partition(":")
    name, number = name.strip().lower(), number.strip()
    if name not in ("fifo", "rr", "other", "nice", "batch", "idle"):
        raise ValueError(f"unknown scheduling policy `{text}`; expected {SCHED_SYNTAX}")
    if name in ("other", "batch", "idle"):
        if sep:
            raise ValueError(f"`{name}` takes no number")
        return name, None
    if not sep:
        if name == "nice":
            raise ValueError('`nice` needs a nice value: "nice:N" with N -20..=19')
        raise ValueError(f'`{name}` needs a priority: "{name}:N" with N 1..=99')
    try:
        value = int(number)
    except ValueError:
        raise ValueError(f"the number of `{name}` must be an integer (got `{number}`)") from None
    if name == "nice":
        if not -20 <= value <= 19:
            raise ValueError(f"the nice value must be between -20 and 19 (got {value})")
    elif not 1 <= value <= 99:
        raise ValueError(f"the priority of `{name}` must be between 1 and 99 (got {value})")
    return name, value


def set_sched(policy):
    """Applies ``policy`` (``"fifo:50"``, ``"rr:10"``, ``"other"``, ``"nice:5"``, ``"batch"``,
    ``"idle"``) to the calling thread. ``other`` and ``nice:N`` also set its nice value."""
    name, value = parse_sched(policy)
    policies = {
        "fifo": os.SCHED_FIFO, "rr": os.SCHED_RR, "other": os.SCHED_OTHER,
        "nice": os.SCHED_OTHER, "batch": os.SCHED_BATCH, "idle": os.SCHED_IDLE,
    }
    priority = value if name in ("fifo", "rr") else 0
    try:
        # pid 0: the calling thread (Linux schedules threads one by one).
        os.sched_setscheduler(0, policies[name], os.sched_param(priority))
    except PermissionError as e:
        raise PermissionError(
            e.errno, f"{policy}: not permitted (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= "
            f"{priority}; systemd's RestrictRealtime=yes forbids it)") from None
    if name in ("other", "nice"):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), value or 0)


def set_cpus(cpus):
    """Restricts the calling thread to ``cpus`` (an iterable of CPU indices)."""
    cpus = list(cpus)
    if not cpus:
        raise ValueError("must list at least one CPU")
    if len(set(cpus)) != len(cpus):
        raise ValueError("a CPU is listed twice")
    os.sched_setaffinity(0, cpus)


def get_sched():
    """The calling thread's policy spelled as :func:`set_sched` takes it, and its CPUs."""
    names = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr", os.SCHED_OTHER: "other",
             os.SCHED_BATCH: "batch", os.SCHED_IDLE: "idle"}
    policy = names.get(os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0),
                       "unknown")
    if policy in ("fifo", "rr"):
        policy = f"{policy}:{os.sched_getparam(0).sched_priority}"
    elif policy == "other":
        nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        policy = f"nice:{nice}" if nice else "other"
    return policy, sorted(os.sched_getaffinity(0))
