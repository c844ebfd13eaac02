"""The control socket's requests: parsing a line, the dispatch table, the handlers' replies
(a real loop and tuning behind a stand-in server, no sockets)."""

from __future__ import annotations

import re
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest

from balancer_daemon.control_clients import MAX_LINE_BYTES
from balancer_daemon.control_recording import Recording
from balancer_daemon.control_requests import (_COMMANDS, _FIELDS, ControlRequests, parse_request,
                                              spawn_inline, spawn_thread)
from balancer_daemon.loop import ControlLoop
from balancer_daemon.tuning import RequestError, Tuning

DOC = Path(__file__).resolve().parents[1] / "docs" / "CONTROL.md"


class Saver:
    def __init__(self):
        self.saved = []

    def save(self, values):
        self.saved.append(values)
        return {"path": "/etc/balancer/balancer.yaml", "changed": []}


@pytest.fixture
def server(cfg):
    period = 1.0 / cfg.controller.rate_hz
    runner = SimpleNamespace(loop=ControlLoop(cfg, None, t0=0.0), period_s=period,
                             link=SimpleNamespace(state="ready"), stats=SimpleNamespace(ticks=3))
    return SimpleNamespace(runner=runner, tuning=Tuning(cfg), saver=None, spawn=spawn_inline,
                           recording=Recording(), clients=[], last_record=None,
                           service_sum_s=0.0, service_max_s=0.0, services=0)


def client():
    c = SimpleNamespace(sub=None, pending=[])
    c.defer = lambda rid, poll: c.pending.append((rid, poll))
    return c


@pytest.mark.parametrize("line,words", [
    (None, f"longer than {MAX_LINE_BYTES} bytes"),
    (b"  ", "empty request line"),
    (b"{nope", "malformed JSON"),
    (b"\xff\xfe", "malformed JSON"),
    (b"[1]", "a request is a JSON object"),
])
def test_a_bad_line_is_refused_in_words(line, words):
    with pytest.raises(RequestError, match=re.escape(words)):
        parse_request(line)


def test_the_table_serves_every_request_the_protocol_documents():
    documented = re.findall(r"^### `(\w+)`(?: / `(\w+)`)?", DOC.read_text(), re.M)
    names = {n for pair in documented for n in pair if n}
    assert names == set(_COMMANDS) == set(_FIELDS)


def test_unknown_cmd_and_unknown_field(server):
    reqs = ControlRequests(server)
    with pytest.raises(RequestError, match="unknown cmd 'x'; known: status, get, set, level"):
        reqs.dispatch(client(), 0.0, {"cmd": "x"})
    with pytest.raises(RequestError, match=r"get: unknown field 'verbose' \(known: cmd, id, keys\)"):
        reqs.dispatch(client(), 0.0, {"cmd": "get", "verbose": True})


def test_set_then_get_and_status(server, cfg):
    reqs = ControlRequests(server)
    reply = reqs.dispatch(client(), 1.0, {"cmd": "set", "values": {"kd": 9.5}})
    assert reply["ok"] and reply["t"] == 1.0 and reply["values"]["kd"] == 9.5
    assert reqs.dispatch(client(), 1.0, {"cmd": "get", "keys": ["controller.kd", "setpoint"]}) == \
        {"ok": True, "values": {"controller.kd": 9.5, "setpoint": [0.0, 0.0]}}
    st = reqs.dispatch(client(), 1.0, {"cmd": "status"})
    assert st["loop"]["ticks"] == 3 and st["loop"]["rate_hz"] == cfg.controller.rate_hz
    assert st["ball"] is None and st["recording"] is None and st["clients"] == 0


def test_subscribe_and_unsubscribe_change_the_clients_stream(server):
    reqs = ControlRequests(server)
    c = client()
    reply = reqs.dispatch(c, 0.0, {"cmd": "subscribe", "rate_hz": 5, "fields": ["t"]})
    assert reply == {"ok": True, "subscribed": {"rate_hz": 5, "fields": ["t"]}}
    assert c.sub.fields == ("t",) and c.sub.period_s == pytest.approx(0.2)
    assert reqs.dispatch(c, 0.0, {"cmd": "unsubscribe"}) == {"ok": True, "sent": 0,
                                                              "dropped_total": 0}
    assert c.sub is None


def test_save_is_deferred_to_the_worker_with_a_snapshot(server):
    reqs = ControlRequests(server)
    c = client()
    with pytest.raises(RequestError, match="did not come from a file"):
        reqs.dispatch(c, 0.0, {"cmd": "save"})
    server.saver = Saver()
    assert reqs.dispatch(c, 0.0, {"cmd": "save", "id": 4}) is None
    (rid, poll), = c.pending
    assert rid == 4 and poll()["ok"] and server.saver.saved[0]["controller.kp"] == \
        server.tuning.dotted_values()["controller.kp"]


def test_level_and_resume(server):
    reqs = ControlRequests(server)
    assert reqs.dispatch(client(), 0.0, {"cmd": "resume"})["note"] == "nothing to resume"
    assert reqs.dispatch(client(), 0.0, {"cmd": "level"})["state"] == "FAULT"
    server.runner.link.state = "handshaking"
    with pytest.raises(RequestError, match="link to the rig is handshaking"):
        reqs.dispatch(client(), 0.1, {"cmd": "resume"})
    server.runner.link.state = "ready"
    assert reqs.dispatch(client(), 0.2, {"cmd": "resume"})["state"] == "LEVEL"


def test_a_threaded_job_reports_its_refusal():
    def job():
        raise RequestError("disk full")

    poll = spawn_thread(job)
    for th in threading.enumerate():
        if th.name == "balancer-control-job":
            th.join(5.0)                      # the worker is done (no waiting on time)
    assert poll() == {"ok": False, "error": "disk full"}
