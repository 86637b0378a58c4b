"""set_sched / set_cpus on a thread of their own, read back from the kernel."""

import os
import threading

import pytest

import panoptes


def run_in_thread(f):
    result = {}

    def body():
        try:
            result["value"] = f()
        except BaseException as e:  # re-raised in the test
            result["error"] = e

    t = threading.Thread(target=body)
    t.start()
    t.join()
    if "error" in result:
        raise result["error"]
    return result["value"]


def test_parse_sched_matches_the_daemon():
    assert panoptes.parse_sched("fifo:50") == ("fifo", 50)
    assert panoptes.parse_sched(" RR : 7 ") == ("rr", 7)
    assert panoptes.parse_sched("nice:-20") == ("nice", -20)
    assert panoptes.parse_sched("idle") == ("idle", None)
    for text, reason in [
        ("fifo:100", "the priority of `fifo` must be between 1 and 99 (got 100)"),
        ("nice:20", "the nice value must be between -20 and 19 (got 20)"),
        ("fifo", '`fifo` needs a priority: "fifo:N" with N 1..=99'),
        ("batch:1", "`batch` takes no number"),
        ("fifo:x", "the number of `fifo` must be an integer (got `x`)"),
    ]:
        with pytest.raises(ValueError) as e:
            panoptes.parse_sched(text)
        assert str(e.value) == reason


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux only")
def test_policies_and_cpus_apply_to_the_calling_thread_only():
    before = panoptes.get_sched()

    def body():
        panoptes.set_sched("nice:6")
        nice = panoptes.get_sched()[0]
        panoptes.set_sched("batch")
        batch = panoptes.get_sched()[0]
        cpu = sorted(os.sched_getaffinity(0))[0]
        panoptes.set_cpus([cpu])
        cpus = panoptes.get_sched()[1]
        try:
            panoptes.set_sched("fifo:10")
            rt = panoptes.get_sched()[0]
        except PermissionError as e:
            rt = str(e)
        return nice, batch, cpus, cpu, rt

    nice, batch, cpus, cpu, rt = run_in_thread(body)
    assert (nice, batch, cpus) == ("nice:6", "batch", [cpu])
    assert rt == "fifo:10" or "not permitted" in rt
    # The test's own thread is untouched.
    assert panoptes.get_sched() == before
    with pytest.raises(ValueError):
        panoptes.set_cpus([])
