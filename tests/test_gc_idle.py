"""IdleCollector: the automatic collector's collections, run when the runner says so."""

from __future__ import annotations

import gc
import weakref

from balancer_daemon.gc_idle import IdleCollector


class FakeGc:
    def __init__(self, counts=(0, 0, 0), thresholds=(700, 10, 10)):
        self.counts, self.thresholds = list(counts), thresholds
        self.enabled, self.frozen, self.collected = True, False, []

    def get_count(self):
        return tuple(self.counts)

    def get_threshold(self):
        return self.thresholds

    def isenabled(self):
        return self.enabled

    def enable(self):
        self.enabled = True

    def disable(self):
        self.enabled = False

    def freeze(self):
        self.frozen = True

    def unfreeze(self):
        self.frozen = False

    def collect(self, generation=2):
        self.collected.append(generation)
        self.counts[:generation + 1] = [0] * (generation + 1)
        if generation < 2:
            self.counts[generation + 1] += 1
        return 0


def test_start_collects_freezes_and_turns_automatic_collection_off_until_stop():
    fake = FakeGc()
    c = IdleCollector(fake)
    c.start()
    assert fake.collected == [2] and fake.frozen and not fake.enabled
    c.stop()
    assert not fake.frozen and fake.enabled


def test_collect_runs_the_oldest_generation_whose_count_passed_its_threshold():
    fake = FakeGc()
    c = IdleCollector(fake)
    assert c.collect() is None                      # not started: the automatic one works
    c.start()
    fake.collected.clear()
    fake.counts = [700, 10, 10]
    assert c.collect() is None                      # at the threshold, not past it
    fake.counts = [701, 3, 0]
    assert c.collect() == 0
    fake.counts = [701, 11, 4]
    assert c.collect() == 1
    fake.counts = [701, 11, 11]
    assert c.collect() == 2
    assert fake.collected == [0, 1, 2] and c.collections == [1, 1, 1]


def test_stop_leaves_a_disabled_collector_disabled():
    fake = FakeGc()
    fake.enabled = False
    c = IdleCollector(fake)
    c.start()
    c.stop()
    assert not fake.enabled


def test_cyclic_garbage_made_between_ticks_is_freed_by_the_idle_collections():
    """The real collector: memory stays bounded with automatic collection off."""

    class Node:
        pass

    c = IdleCollector()
    c.start()
    try:
        assert not gc.isenabled()
        first = Node()
        first.self = first                          # a cycle: only the collector frees it
        probe = weakref.ref(first)
        del first
        for _ in range(20000):                      # ticks that allocate and leave cycles
            n = Node()
            n.self = n
            del n
            c.collect()
        assert probe() is None
        assert sum(c.collections) > 0
        assert gc.get_count()[0] <= gc.get_threshold()[0] + 1
    finally:
        c.stop()
    assert gc.isenabled()
