"""LinkCounters and SeqTracker: what the link counts, and lost frames from sequence numbers."""

from __future__ import annotations

from balancer_daemon.link_counters import LinkCounters, SeqTracker


def test_gaps_are_counted_wrap_aware_and_only_when_counting():
    c = LinkCounters()
    s = SeqTracker(c)
    s.track(0xFFFE, True)          # nothing to compare with yet
    s.track(0xFFFF, True)
    s.track(0x0002, True)          # 0x0000 and 0x0001 missing, across the wrap
    assert (c.seq_gaps, c.seq_anomalies) == (2, 0)
    s.track(0x0010, False)         # not ready: followed, not counted
    s.track(0x0005, True)          # backwards
    assert (c.seq_gaps, c.seq_anomalies) == (2, 1)


def test_restart_forgets_or_expects_the_frame_after_a_boot():
    c = LinkCounters()
    s = SeqTracker(c)
    s.track(7, True)
    s.restart()
    s.track(100, True)
    assert c.seq_gaps == 0
    s.restart(0)                   # BOOT had seq 0: 1 is next
    s.track(3, True)
    assert c.seq_gaps == 2


def test_crc_errors_and_totals_come_from_the_decoders_dict():
    dropped = {"crc": 3, "version": 1}
    c = LinkCounters(dropped=dropped)
    dropped["crc"] += 1            # the decoder's live dict
    assert c.crc_errors == 4 and c.dropped_total == 5
    assert c.as_dict()["crc_errors"] == 4
