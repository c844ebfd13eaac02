"""Fault SPECs and the injector: parsing, byte faults, timed faults on the rig."""

from __future__ import annotations

import math

import pytest

from balancer_daemon.config import load_config
from balancer_daemon.errors import UsageError
from balancer_daemon.sim.faults import FaultInjector, FaultPlan, parse_faults
from balancer_daemon.sim.firmware import FirmwareEmulator
from balancer_daemon.sim.rig import SimulatedRig
from firmware_protocol import Ball, Boot, FrameDecoder, encode

FULL = ("corrupt=0.01,drop=0.05,garbage=0.002,disconnect=2.0+0.5,reboot=4.0,lift=6.0+1.0,"
        "stall=x@3.0+0.3,latency=0.03@5.0+1.0")


def test_the_full_spec_parses_and_prints_back():
    plan = parse_faults(FULL)
    assert (plan.corrupt, plan.drop, plan.garbage) == (0.01, 0.05, 0.002)
    assert plan.disconnects == ((2.0, 0.5),) and plan.reboots == (4.0,)
    assert plan.lifts == ((6.0, 1.0),) and plan.stalls == (("x", 3.0, 0.3),)
    assert plan.latencies == ((0.03, 5.0, 1.0),)
    assert parse_faults(plan.describe()) == plan
    assert parse_faults("") == FaultPlan() and parse_faults(None).empty


def test_timed_items_repeat_and_are_sorted():
    plan = parse_faults("reboot=5,reboot=2, disconnect=3+1 ,disconnect=1+0.2")
    assert plan.reboots == (2.0, 5.0) and plan.disconnects == ((1.0, 0.2), (3.0, 1.0))


@pytest.mark.parametrize("spec, bad", [
    ("corrupt=1.5", "corrupt=1.5"), ("drop=x", "drop=x"), ("disconnect=2", "disconnect=2"),
    ("lift=1+0", "lift=1+0"), ("stall=z@1+1", "stall=z@1+1"), ("stall=x1+1", "stall=x1+1"),
    ("latency=-1@1+1", "latency=-1@1+1"), ("reboot=nan", "reboot=nan"), ("bogus=1", "bogus"),
    ("corrupt=0.1,,drop=0.1", "empty item"), ("drop", "drop"), ("reboot=", "reboot="),
])
def test_a_malformed_spec_is_a_usage_error_naming_the_item(spec, bad):
    with pytest.raises(UsageError) as err:
        parse_faults(spec)
    assert bad in str(err.value) and "\n" not in str(err.value)


def _frames(n):
    return [encode(Ball(sensor_time_us=i * 5000, x_m=0.001, y_m=0.0, ball_present=True,
                        beam_count=4), seq=i) for i in range(n)]


def test_byte_faults_are_seeded_and_counted_and_never_pass_a_damaged_frame():
    frames = _frames(4000)
    plan = parse_faults("corrupt=0.05,drop=0.05,garbage=0.02")
    runs = []
    for _ in range(2):
        inj = FaultInjector(plan, seed=11)
        runs.append([inj.frame(f, "to_host") for f in frames])
    assert runs[0] == runs[1]                              # seeded: reproducible
    out, c = runs[0], inj.counts
    assert out.count(b"") == c.dropped and 120 < c.dropped < 280
    assert 120 < c.corrupted < 280 and 30 < c.garbage_bursts < 130
    dec = FrameDecoder()
    got = dec.feed(b"".join(out))
    sent = {(m.seq, m.sensor_time_us) for m in
            (FrameDecoder().feed(f)[0] for f in frames)}
    assert all((m.seq, m.sensor_time_us) in sent for m in got)   # nothing invented
    assert len(got) <= len(frames) - c.dropped - c.corrupted + 2
    assert dec.dropped.get("crc", 0) + sum(dec.dropped.values()) > 0


def test_disconnected_injector_lets_nothing_through():
    inj = FaultInjector(FaultPlan(), seed=0)
    inj.connected = False
    assert inj.frame(b"abc\x00", "to_device") == b""


def test_latency_spikes_add_up_inside_their_windows():
    inj = FaultInjector(parse_faults("latency=0.03@5+1,latency=0.01@5.5+1"), seed=0)
    assert inj.extra_latency_s(4.99) == 0.0
    assert inj.extra_latency_s(5.2) == pytest.approx(0.03)
    assert inj.extra_latency_s(5.7) == pytest.approx(0.04)
    assert inj.extra_latency_s(6.2) == pytest.approx(0.01)


@pytest.fixture
def cfg():
    return load_config("config/balancer.yaml")


def _firmware(cfg):
    sent = []
    rig = SimulatedRig(cfg, 0.01, 0.0)
    fw = FirmwareEmulator(cfg, rig, send=sent.append)
    fw.boot(0.0)
    return fw, sent


def test_timed_faults_act_on_the_firmware_and_the_rig_at_their_times(cfg):
    fw, sent = _firmware(cfg)
    toggles = []
    inj = FaultInjector(parse_faults("disconnect=0.1+0.2,reboot=0.5,lift=0.6+0.1,stall=y@0.8+0.1"),
                        seed=0, on_disconnect=toggles.append)
    inj.apply_until(0.15, fw)
    assert toggles == [True] and not inj.connected and inj.counts.disconnects == 1
    inj.apply_until(0.45, fw)
    assert toggles == [True, False] and inj.connected
    n = len(sent)
    inj.apply_until(0.55, fw)
    assert isinstance(FrameDecoder().feed(b"".join(sent[n:]))[0], Boot) and fw.boot_time == 0.5
    inj.apply_until(0.65, fw)
    assert fw.rig.ball_lifted
    reading = fw.rig.scan()
    assert reading is None or not reading[2]                 # the grid sees no ball
    inj.apply_until(0.75, fw)
    assert not fw.rig.ball_lifted and math.hypot(*fw.rig.truth[:2]) == 0.0
    inj.apply_until(0.85, fw)
    assert fw.servo_fault and fw.rig._stalled["y"]
    inj.apply_until(1.0, fw)
    assert not fw.rig._stalled["y"] and fw.servo_fault      # latched until a reset
    assert [w for _, w in inj.log] == ["unplug", "replug", "reboot", "lift", "put_back",
                                       "stall y", "stall_detected y", "unstall y"]
    assert inj.next_event_s == math.inf


def test_a_stalled_servo_holds_its_angle(cfg):
    rig = SimulatedRig(cfg)
    rig.command_servos(0.1, 0.1)
    rig.advance_to(0.05)
    phi = rig.servo_x.phi
    rig.stall_servo("x", True)
    rig.command_servos(-0.2, -0.2)
    rig.advance_to(0.3)
    assert rig.servo_x.phi == pytest.approx(phi, abs=0.01)
    assert rig.servo_y.phi == pytest.approx(-0.2, abs=0.01)
    rig.stall_servo("x", False)
    rig.command_servos(-0.2, -0.2)
    rig.advance_to(0.6)
    assert rig.servo_x.phi == pytest.approx(-0.2, abs=0.01)


def test_sim_and_simrig_refuse_a_bad_spec_in_one_line(capsys):
    from balancer_daemon import cli

    assert cli.main(["sim", "--faults", "drop=2"]) == 2
    assert cli.main(["simrig", "--faults", "stall=q@1+1", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["balancer: --faults: bad item 'drop=2': probability must be in [0, 1]",
                   "balancer: --faults: bad item 'stall=q@1+1': the axis must be x or y"]


def test_sim_reports_what_the_rig_saw_and_injected(tmp_path):
    import json

    from balancer_daemon import cli

    out = tmp_path / "m.json"
    assert cli.main(["sim", "--scenario", "hold", "--duration", "1", "--faults", "drop=0.1",
                     "--json", str(out)]) == 0
    m = json.loads(out.read_text())
    assert m["faults"] == "drop=0.1" and m["faults_injected"]["dropped"] > 10
    assert m["balls_sent"] > 150 and m["latency_ms_p50"] > 0 and m["frames_unanswered_pct"] > 5
