"""Link events: kinds as an enum, text for logs, a bounded log drained by the runner."""

from __future__ import annotations

import pytest

from balancer_daemon.link_events import EventLog, LinkEvent, LinkEventKind


def test_a_string_kind_becomes_the_enum_and_reads_as_text():
    e = LinkEvent(1.5, "device_lost", "/dev/ttyACM0: gone")
    assert e.kind is LinkEventKind.DEVICE_LOST and e.kind == "device_lost"
    assert str(e) == "device_lost: /dev/ttyACM0: gone"
    with pytest.raises(ValueError):
        LinkEvent(0.0, "exploded", "")


def test_the_log_keeps_the_newest_and_drains_once():
    log = EventLog(capacity=3)
    for k in range(5):
        log.add(float(k), LinkEventKind.OPENED, str(k))
    assert [e.detail for e in log.snapshot()] == ["2", "3", "4"]
    assert [e.time_s for e in log.drain()] == [2.0, 3.0, 4.0]
    assert log.drain() == []
