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


# --------------------------------------------------------------------------- the daemon under faults
# Lock-step runs of the daemon's very loop, runner and link against the faulted rig: what
# the daemon saw is compared with what the firmware really sent and received.

from balancer_daemon.loop import ControlLoop  # noqa: E402
from balancer_daemon.sim.firmware import WATCHDOG_S  # noqa: E402
from balancer_daemon.simulation import run_lockstep, score  # noqa: E402
from firmware_protocol import Level, Servo, Status  # noqa: E402


class RecordingLoop(ControlLoop):
    """The real loop, keeping every frame it was given and every command it returned."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.frames, self.commands = [], []

    def step(self, now, frame):
        command, record = super().step(now, frame)
        if frame is not None:
            self.frames.append(frame)
        if command is not None:
            self.commands.append((now, command))
        return command, record


def faulted(cfg, spec, scenario="hold", duration=None, seed=5):
    loops = []

    def factory(*a, **k):
        loops.append(RecordingLoop(*a, **k))
        return loops[-1]

    result = run_lockstep(cfg, scenario, duration, seed=seed, loop_factory=factory,
                          faults=parse_faults(spec), record_frames=True)
    return result, loops[0]


def _key(m):
    return (type(m).__name__, m.seq, tuple(getattr(m, f) for f in m.__dataclass_fields__
                                           if f != "seq"))


def assert_clean_view(cfg, result, loop):
    """No corrupted frame became a measurement or a command; every command was sane."""
    sent = {_key(m) for _, m in result.sim.sent}
    assert loop.frames and all(_key(f) in sent for f in loop.frames)
    issued = {(round(c.phi_x_rad, 6), round(c.phi_y_rad, 6)) for _, c in loop.commands
              if isinstance(c, Servo)}
    got = [m for _, m in result.sim.received if isinstance(m, Servo)]
    assert got and all((round(m.phi_x_rad, 6), round(m.phi_y_rad, 6)) in issued for m in got)
    lim, slew = cfg.limits.phi_max, cfg.limits.phidot_max
    prev = None
    for t, c in loop.commands:
        if isinstance(c, Level):
            prev = None
            continue
        assert math.isfinite(c.phi_x_rad) and math.isfinite(c.phi_y_rad)
        assert abs(c.phi_x_rad) <= lim + 1e-9 and abs(c.phi_y_rad) <= lim + 1e-9
        if prev is not None and t > prev[0]:
            dt = t - prev[0]
            assert abs(c.phi_x_rad - prev[1].phi_x_rad) <= slew * dt + 1e-6
            assert abs(c.phi_y_rad - prev[1].phi_y_rad) <= slew * dt + 1e-6
        prev = (t, c)


def transitions(result, after=0.0):
    return [(t, to.name, why) for t, _frm, to, why in result.transitions if t >= after]


@pytest.fixture(scope="module")
def clean_hold(cfg_module):
    return score(cfg_module, "hold", run_lockstep(cfg_module, "hold", seed=5))


@pytest.fixture(scope="module")
def cfg_module():
    return load_config("config/balancer.yaml")


def test_every_fault_at_once_crashes_nothing_and_every_command_is_sane(cfg_module, caplog):
    caplog.set_level("INFO")
    result, loop = faulted(cfg_module, FULL, duration=9.0)
    assert_clean_view(cfg_module, result, loop)
    c = result.link.counters
    assert c.crc_errors > 0 and c.seq_gaps > 0 and c.device_errors >= 1
    assert c.firmware_resets == 1 and c.dropped_total > c.crc_errors     # garbage too
    reasons = " | ".join(why for _, _, why in transitions(result))
    for what in ("link down", "firmware reset (BOOT)", "servo fault"):
        assert what in reasons
    # the stall (FAULT, levelled with one servo jammed) lets the ball go; the reboot clears
    # the fault and the ball put back after the lift is balanced again
    assert transitions(result)[-1][1] == "BALANCING" and transitions(result)[-1][0] > 7.0
    log = caplog.text
    for what in ("device_lost", "firmware_reset", "FAULT", "servo fault"):
        assert what in log


def test_corrupt_and_drop_keep_the_ball_on_within_twice_the_clean_rms(cfg_module, clean_hold):
    result, loop = faulted(cfg_module, "corrupt=0.01,drop=0.05")
    m = score(cfg_module, "hold", result)
    assert not m["ball_lost"] and result.fell_off_at is None
    assert m["steady_state_rms_mm"] <= 2.0 * clean_hold["steady_state_rms_mm"]
    assert_clean_view(cfg_module, result, loop)
    c = result.link.counters
    inj = result.sim.injector.counts
    assert c.crc_errors > 0 and c.seq_gaps >= inj.by_direction["to_host"] // 2
    assert result.sim.firmware.bad_frames_rx > 0           # the host's frames were hit too


@pytest.mark.parametrize("outage_s", [0.5, 4.0])
def test_disconnect_the_watchdog_levels_and_the_daemon_resumes_quickly(cfg_module, caplog,
                                                                       outage_s):
    caplog.set_level("INFO")
    result, loop = faulted(cfg_module, f"disconnect=2.0+{outage_s}", duration=3.0 + outage_s)
    assert_clean_view(cfg_module, result, loop)
    trips = [t for t, m in result.sim.sent if isinstance(m, Status) and m.watchdog_tripped]
    # the firmware levels by itself within its watchdog time (+ one scan to notice)
    assert trips and 2.0 < trips[0] <= 2.0 + WATCHDOG_S + 0.0051
    back = [t for t, to, _ in transitions(result, after=2.0 + outage_s) if to == "BALANCING"]
    assert back and back[0] - (2.0 + outage_s) <= 0.3
    assert result.link.counters.device_errors >= 1
    assert "device_lost" in caplog.text and "reconnect" in caplog.text


def test_reboot_handshakes_again_and_resumes_from_level(cfg_module):
    result, loop = faulted(cfg_module, "reboot=2.0", duration=3.5)
    assert_clean_view(cfg_module, result, loop)
    assert result.link.counters.firmware_resets == 1
    tr = transitions(result, after=2.0)
    assert tr[0][1] == "HANDSHAKE" and "firmware reset" in tr[0][2]
    assert [to for _, to, _ in tr[:3]] == ["HANDSHAKE", "LEVEL", "BALANCING"]
    first = next(c for t, c in loop.commands if t > tr[0][0] and isinstance(c, Servo))
    step = cfg_module.limits.phidot_max / cfg_module.controller.rate_hz * 1.5
    assert abs(first.phi_x_rad) <= step and abs(first.phi_y_rad) <= step   # from level
    assert not score(cfg_module, "hold", result)["ball_lost"] or result.fell_off_at is None


def test_lift_is_ball_lost_within_a_frame_and_balancing_resumes(cfg_module):
    result, loop = faulted(cfg_module, "lift=2.0+1.0", duration=5.0)
    assert_clean_view(cfg_module, result, loop)
    lost = [t for t, to, _ in transitions(result, after=2.0) if to == "BALL_LOST"]
    absent = [t for t, m in result.sim.sent if t >= 2.0 and getattr(m, "ball_present", True) is False]
    assert lost and absent and lost[0] - absent[0] <= 1.5 / cfg_module.controller.rate_hz + 0.003
    back = [t for t, to, _ in transitions(result, after=3.0) if to == "BALANCING"]
    assert back and back[0] < 3.5
    assert result.fell_off_at is None


def test_a_stalled_servo_is_a_fault_the_daemon_levels_for(cfg_module):
    result, loop = faulted(cfg_module, "stall=x@2.0+0.3", duration=3.0)
    assert_clean_view(cfg_module, result, loop)
    fault = [t for t, to, why in transitions(result, after=2.0) if to == "FAULT"]
    assert fault and "servo fault" in transitions(result, after=2.0)[0][2]
    assert fault[0] - 2.0 <= 0.15                     # the next STATUS carries the flag
    assert all(isinstance(c, Level) for t, c in loop.commands if t > fault[0])


def test_a_latency_spike_is_ridden_out_and_shows_as_a_frame_gap(cfg_module, caplog):
    caplog.set_level("INFO")
    result, loop = faulted(cfg_module, "latency=0.03@2.0+1.0", duration=4.0)
    assert_clean_view(cfg_module, result, loop)
    m = score(cfg_module, "hold", result)
    assert not m["ball_lost"] and result.fell_off_at is None
    # the runner ticked on its timeout while the frames were held up, and said so
    assert result.run_stats.missed_frames >= 3 and m["timeout_ticks"] >= 3
    gaps = [text for t, text in result.events if "resumed after" in text]
    assert gaps and 2.0 < [t for t, text in result.events if "resumed after" in text][0] < 2.1
    assert "BALL frames resumed after" in caplog.text
