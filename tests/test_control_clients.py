"""One control-socket client: lines in, the size limit, replies queued and sent (socketpairs)."""

from __future__ import annotations

import json
import math
import socket

import pytest

from balancer_daemon.control_clients import (CLIENT_BACKLOG_BYTES, MAX_LINE_BYTES, NO_LINE,
                                             RECV_BYTES, ClientConnection, encode_line)


@pytest.fixture
def pair():
    mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    theirs.setblocking(False)
    mine.setblocking(False)
    yield mine, ClientConnection(theirs)
    mine.close()
    theirs.close()


def test_lines_are_split_and_a_partial_line_waits(pair):
    mine, c = pair
    mine.sendall(b'{"a": 1}\n{"b"')
    c.read()
    assert c.next_line() == b'{"a": 1}'
    assert c.next_line() is NO_LINE
    mine.sendall(b": 2}\n")
    c.read()
    assert c.next_line() == b'{"b": 2}' and c.next_line() is NO_LINE


def test_an_over_long_line_is_one_none_and_the_next_line_is_served(pair):
    _, c = pair
    c.rbuf += b"x" * (MAX_LINE_BYTES + 1)          # no newline yet: refused already
    assert c.next_line() is None and c.skipping
    c.rbuf += b"y" * 100
    assert c.next_line() is NO_LINE and not c.rbuf   # the rest of it is discarded
    c.rbuf += b"end\nnext\n"
    assert c.next_line() == b"next"
    c.rbuf += b"z" * (MAX_LINE_BYTES + 1) + b"\n"     # a whole over-long line at once
    assert c.next_line() is None and not c.skipping
    c.rbuf += b"x" * MAX_LINE_BYTES + b"\n"           # at the limit: served
    assert len(c.next_line()) == MAX_LINE_BYTES


def test_read_stops_while_requests_are_queued_and_notices_a_peer_gone(pair):
    mine, c = pair
    c.rbuf += b"q" * RECV_BYTES
    mine.sendall(b"more\n")
    c.read()
    assert len(c.rbuf) == RECV_BYTES                  # the socket holds the rest back
    c.rbuf.clear()
    c.read()
    assert bytes(c.rbuf) == b"more\n" and not c.closed
    mine.close()
    c.read()
    assert c.closed and c.next_line() is NO_LINE


def test_replies_are_sent_as_json_lines_and_a_reader_that_never_reads_is_dropped(pair):
    mine, c = pair
    c.send({"ok": True, "x": math.nan, "nested": [math.inf, 1.5]})
    c.flush()
    assert json.loads(mine.recv(4096)) == {"ok": True, "x": None, "nested": [None, 1.5]}
    big = {"pad": "p" * 65536}
    for _ in range(4 * CLIENT_BACKLOG_BYTES // len(big["pad"])):
        c.send(big)
        c.flush()                                     # the socket fills up, then wbuf grows
        if c.closed:
            break
    assert c.closed and len(c.wbuf) > CLIENT_BACKLOG_BYTES


def test_deferred_replies_go_out_when_ready_with_their_id(pair):
    _, c = pair
    ready = {}
    c.defer(3, lambda: ready.get(3))
    c.defer(None, lambda: {"ok": True, "n": 2})
    c.poll_pending()
    assert json.loads(c.wbuf) == {"ok": True, "n": 2} and len(c.pending) == 1
    c.wbuf.clear()
    ready[3] = {"ok": True, "n": 1}
    c.poll_pending()
    assert json.loads(c.wbuf) == {"ok": True, "n": 1, "id": 3} and not c.pending


def test_encode_line_stringifies_what_json_does_not_know():
    line = encode_line({"path": __import__("pathlib").Path("/tmp/x")})
    assert line.endswith(b"\n") and json.loads(line) == {"path": "/tmp/x"}
