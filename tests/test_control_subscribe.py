"""A telemetry subscription: the request's checks, the rate grid, drops told to the client."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from balancer_daemon.control_recording import RECORD_FIELDS
from balancer_daemon.control_subscribe import SUBSCRIBER_BACKLOG_BYTES, Subscription, publish
from balancer_daemon.tuning import RequestError

TICK_S = 0.005


def record(t):
    return SimpleNamespace(**{f: 0.0 for f in RECORD_FIELDS} | {"t": t, "x_est": float("nan")})


@pytest.mark.parametrize("req,words", [
    ({"rate_hz": 0}, "rate_hz must be a number in (0, 200]"),
    ({"rate_hz": True}, "rate_hz must be"),
    ({"rate_hz": 201}, "rate_hz must be"),
    ({"fields": "t"}, "fields must be a list"),
    ({"fields": ["t", "mood"]}, "unknown field 'mood'"),
])
def test_a_bad_subscribe_is_refused(req, words):
    with pytest.raises(RequestError, match=words.replace("(", r"\(").replace("]", r"\]")):
        Subscription.from_request(req, TICK_S)


def test_defaults_every_field_at_10_hz_and_near_the_loop_rate_every_record():
    sub = Subscription.from_request({}, TICK_S)
    assert sub.fields == RECORD_FIELDS and sub.period_s == pytest.approx(0.1)
    assert Subscription.from_request({"rate_hz": 195}, TICK_S).period_s == 0.0


def test_records_come_on_the_rate_grid_with_their_fields_and_count():
    sub = Subscription.from_request({"rate_hz": 20, "fields": ["t", "x_est"]}, TICK_S)
    lines = [sub.offer(k * TICK_S, TICK_S, 0, record(k * TICK_S), {}) for k in range(200)]
    sent = [json.loads(ln) for ln in lines if ln is not None]
    assert len(sent) == 20 and [s["n"] for s in sent] == list(range(20))
    assert sent[1]["record"] == {"t": pytest.approx(0.05), "x_est": None}
    assert sub.summary() == {"sent": 20, "dropped_total": 0}


def test_a_full_queue_drops_records_and_the_next_one_says_how_many():
    sub = Subscription.from_request({"rate_hz": 200, "fields": ["t"]}, TICK_S)
    assert sub.offer(0.0, TICK_S, 0, record(0.0), {}) is not None
    for k in range(1, 4):
        assert sub.offer(k * TICK_S, TICK_S, SUBSCRIBER_BACKLOG_BYTES + 1, record(0), {}) is None
    head = json.loads(sub.offer(4 * TICK_S, TICK_S, 0, record(0.02), {}))
    assert (head["n"], head["dropped"], head["dropped_total"]) == (1, 3, 3)
    head = json.loads(sub.offer(5 * TICK_S, TICK_S, 0, record(0.025), {}))
    assert head["dropped"] == 0 and "dropped_total" not in head
    assert sub.summary() == {"sent": 3, "dropped_total": 3}


def test_publish_feeds_open_subscribers_only():
    def client(sub, closed=False):
        return SimpleNamespace(sub=sub, closed=closed, wbuf=bytearray())

    a = client(Subscription(0.0, ("t",)))
    b = client(Subscription(0.0, ("t",)), closed=True)
    c = client(None)
    publish([a, b, c], 1.0, record(1.0), TICK_S)
    assert json.loads(a.wbuf)["record"] == {"t": 1.0}
    assert not b.wbuf and not c.wbuf and b.sub.sent == 0
