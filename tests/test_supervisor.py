"""The controller's state machine on its own: no bus, no clock, no law (a stand-in output)."""
from collections import namedtuple
from dataclasses import replace

import pytest

from rtctl.can.codec import ControllerState as S, DriveStatus, FaultCode
from rtctl.config import Runtime
from rtctl.supervisor import ZERO4, Supervisor

Out = namedtuple("Out", "motor_torque e1 e2 singular ref eta1")
T = 0.002


def law_of(torque=(10.0, 11.0, 12.0, 13.0), e=0.0, singular=False, speed=1.0):
    calls = []

    def law(now, t):
        calls.append((now, t))
        return Out(torque, e, 0.0, singular, (0.0, 0.0, speed, 0.0), 0.01)
    law.calls = calls
    return law


def running(rt=None, law=None):
    sup = Supervisor(rt or Runtime(), eta1_min=0.2)
    law = law or law_of()
    sup.step(0.0, False, float("nan"), 1, law)
    assert sup.state == S.WAIT_ESTIMATE and sup.torque == ZERO4 and not law.calls
    sup.step(T, True, 0.001, 0, law)
    assert sup.state == S.RUNNING and sup.t_run0 == T and law.calls == [(T, 0.0)]
    return sup, law


def test_waits_for_a_fresh_estimate_then_runs_the_law_on_its_own_clock():
    sup, law = running()
    sup.step(3 * T, True, 0.001, 0, law)
    assert law.calls[-1] == (3 * T, pytest.approx(2 * T)) and sup.torque == (10.0, 11.0, 12.0, 13.0)
    assert [text for _, _, text in sup.events] == ["state INIT -> WAIT_ESTIMATE",
                                                   "state WAIT_ESTIMATE -> RUNNING: estimate age 1.0 ms"]


def test_an_old_estimate_is_not_taken_and_a_stale_one_stops_the_robot():
    sup = Supervisor(Runtime(), 0.2)
    sup.step(0.0, True, 0.6, 0, law_of())          # older than max_age_s 0.5
    assert sup.state == S.WAIT_ESTIMATE
    sup, law = running()
    sup.step(2 * T, False, 0.001, 26, law)
    assert sup.state == S.STOPPED and sup.fault == FaultCode.ESTIMATE_TIMEOUT and sup.torque == ZERO4
    assert "no newer estimate for 26 periods" in sup.events[-2][2]


def test_the_ramped_safe_stop_goes_linearly_to_zero_then_stops():
    sup, law = running(replace(Runtime(), safe_stop="ramp", ramp_s=0.1))
    sup.step(2 * T, True, 0.001, 0, law_of(e=5.0))   # beyond max_tracking_error_m
    assert sup.state == S.FAULT and sup.fault == FaultCode.TRACKING_ERROR
    assert sup.torque == pytest.approx((10.0, 11.0, 12.0, 13.0))     # the ramp starts where the law was
    sup.step(2 * T + 0.05, True, 0.001, 0, law)
    assert sup.torque == pytest.approx((5.0, 5.5, 6.0, 6.5)) and len(law.calls) == 1
    sup.step(2 * T + 0.1, True, 0.001, 0, law)
    assert sup.state == S.STOPPED and sup.torque == ZERO4


def test_an_estop_latches_and_forbids_a_rearm_a_fault_does_not():
    sup, law = running()
    sup.on_drive_status(3 * T, DriveStatus(0, 0, 0, 0, 0.0, 0.0, 1, 1, 0, 0, 0))   # drive watchdog
    sup.step(4 * T, True, 0.001, 0, law)
    assert sup.state == S.STOPPED and sup.fault == FaultCode.DRIVE_WATCHDOG
    assert sup.rearm(5 * T) and sup.state == S.WAIT_ESTIMATE and sup.fault == FaultCode.NONE
    sup.step(6 * T, True, 0.001, 0, law)
    sup.on_estop(7 * T)
    sup.step(8 * T, True, 0.001, 0, law)
    assert sup.state == S.STOPPED and sup.fault == FaultCode.ESTOP and sup.estop
    assert not sup.rearm(9 * T) and sup.state == S.STOPPED


def test_invalid_estimate_frames_beyond_the_limit_within_a_second():
    sup, law = running(replace(Runtime(), invalid_limit=3))
    for i in range(3):
        sup.on_invalid_estimate(0.1 + 0.4 * i)      # three within a second: at the limit
    assert sup.state == S.RUNNING
    sup.on_invalid_estimate(1.2)                    # the one at 0.1 has left the window
    assert sup.state == S.RUNNING
    sup.on_invalid_estimate(1.25)
    assert sup.state == S.FAULT and sup.fault == FaultCode.ESTIMATE_INVALID


def test_bus_errors_a_send_failure_stops_at_once_a_receive_failure_only_when_running():
    sup = Supervisor(Runtime(), 0.2)
    sup.on_bus_error(0.0, "error frame")
    assert sup.state == S.INIT
    sup.on_bus_error(0.0, "send failed", running_only=False)
    assert sup.state == S.FAULT and sup.fault == FaultCode.BUS_ERROR


def test_the_singularity_only_while_the_reference_moves_and_for_longer_than_singular_s():
    rt = Runtime()
    sup, _ = running(rt)
    slow = law_of(singular=True, speed=0.1)
    for k in range(2, 2 + int(2 * rt.singular_s / T)):
        sup.step(k * T, True, 0.001, 0, slow)
    assert sup.state == S.RUNNING
    fast = law_of(singular=True, speed=1.0)
    k0 = 1000
    sup.step(k0 * T, True, 0.001, 0, fast)
    sup.step(k0 * T + rt.singular_s * 1.01, True, 0.001, 0, fast)
    assert sup.fault == FaultCode.SINGULARITY


def test_a_stop_request_is_the_same_safe_stop_with_no_fault():
    sup, law = running()
    sup.request_stop()
    sup.step(3 * T, True, 0.001, 0, law)
    assert sup.state == S.STOPPED and sup.fault == FaultCode.NONE and len(law.calls) == 1
