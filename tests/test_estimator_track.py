"""TrackPolicy: gating, re-acquisition on consistent outliers, ball loss."""

from __future__ import annotations

from balancer_daemon.estimator.track import (ACQUIRE_FRAMES, MAX_BALL_SPEED_M_S, REACQUIRE_FRAMES,
                                             FrameStatus, TrackPolicy)

SCAN = 0.005


def policy(**kw):
    args = dict(gate_sigma=5.0, position_limit_m=0.1, pitch_m=0.0025, lost_after_missing=10,
                lost_after_rejected=8, scan_period_s=SCAN)
    args.update(kw)
    return TrackPolicy(**args)


def test_gate_on_distance_and_plate():
    tr = policy()
    assert not tr.gated_out(0.0, 24.9, 0.0, 0.0)
    assert tr.gated_out(0.0, 25.1, 0.0, 0.0)
    assert tr.gated_out(0.0, 0.0, 0.2, 0.0)           # off the plate, whatever the filter says
    assert tr.gated_out(0.0, float("nan"), 0.0, 0.0)


def test_consistent_outliers_give_a_restart_velocity():
    tr = policy()
    again = None
    for k in range(REACQUIRE_FRAMES):
        again = tr.reject(k * SCAN, 0.02 + 0.1 * k * SCAN, -0.01)
    vx, vy, span = again
    assert abs(vx - 0.1) < 1e-9 and vy == 0.0 and abs(span - (REACQUIRE_FRAMES - 1) * SCAN) < 1e-12
    assert tr.reacquisitions == 1 and tr.outliers == REACQUIRE_FRAMES


def test_implausible_or_scattered_outliers_lose_the_ball():
    tr = policy()
    # too fast to be a ball: restart refused
    for k in range(REACQUIRE_FRAMES):
        assert tr.reject(k * SCAN, -0.05 + 2.0 * MAX_BALL_SPEED_M_S * SCAN * k, 0.0) is None
    tr = policy()
    for k in range(8):
        assert tr.reject(k * SCAN, -0.05 if k % 2 else 0.05, 0.0) is None
    assert tr.lost and "8 outlier frames" in tr.lost_reason


def test_missing_frames_and_silence_lose_the_ball():
    tr = policy()
    tr.started(0.0)
    assert tr.consistent_frames == 1
    for _ in range(9):
        tr.missing_frame("ball absent", tracking=True)
    assert not tr.lost
    tr.missing_frame("ball absent", tracking=True)
    assert tr.lost and tr.lost_reason == "ball absent: 10 frames in a row"
    tr.reset("new ball")
    assert not tr.lost and tr.lost_reason == "new ball"
    tr.started(1.0)
    tr.silence(1.0 + 10.4 * SCAN, tracking=True)
    assert not tr.lost
    tr.silence(1.0 + 10.6 * SCAN, tracking=True)
    assert tr.lost and tr.lost_reason.startswith("no ball frame for")


def test_acceptance_counts_and_status_is_an_enum():
    tr = policy()
    tr.started(0.0)
    for _ in range(ACQUIRE_FRAMES):
        tr.accept()
    assert tr.accepted == ACQUIRE_FRAMES and tr.consistent_frames == ACQUIRE_FRAMES + 1
    tr.late_frame()
    tr.gap(3)
    assert tr.late == 1 and tr.missing == 4 and tr.consecutive_missing == 3
    assert FrameStatus("accepted") is FrameStatus.ACCEPTED and len(FrameStatus) == 7


def test_admit_is_the_gate_and_accept_in_one_call():
    tr, ref = policy(), policy()
    tr.started(0.0)
    ref.started(0.0)
    ref.reject(0.0, 0.5, 0.0)                # off the plate: counted, not a candidate
    tr.reject(0.0, 0.5, 0.0)
    assert tr.admit(0.01, 24.9, 0.0, 0.0)
    assert not ref.gated_out(0.01, 24.9, 0.0, 0.0)
    ref.accept()
    figures = ("accepted", "consecutive_rejected", "consistent_frames", "consecutive_missing")
    assert [getattr(tr, f) for f in figures] == [getattr(ref, f) for f in figures]
    for d2, z in ((25.1, 0.0), (0.0, 0.2), (float("nan"), 0.0)):
        assert not tr.admit(0.02, d2, z, 0.0)
    assert tr.accepted == 1
    tr.retract()                              # the update failed after all
    assert tr.accepted == 0
