"""Pacing of the control cycle by SYNC answers (`hardware.pacing`), on a test clock."""

import threading

from can_rig import SimClock
import pytest
from snake_path_follower.hardware.pacing import SILENT_PERIODS, SyncPacing

PERIOD = 0.01


def test_the_highest_cob_id_paces_and_each_answer_is_one_cycle():
    clock = SimClock()
    pacer = SyncPacing([0x181, 0x18F, 0x185], PERIOD, clock)
    assert pacer.pacing == 1
    stop = threading.Event()
    pacer.begin()
    pacer.count()
    pacer.count()  # a late cycle finds two answers: it runs once, for the newest
    assert pacer.next_cycle(stop, lambda: [None] * 3) == clock()
    assert pacer.answered == 2
    stop.set()
    assert pacer.next_cycle(stop, lambda: [None] * 3) is None


def test_a_silent_pacing_drive_hands_the_pacing_to_the_latest_answer():
    clock = SimClock()
    pacer = SyncPacing([0x181, 0x18F], PERIOD, clock)
    pacer.begin()
    clock.advance(SILENT_PERIODS * PERIOD + 1e-6)
    assert pacer.next_cycle(threading.Event(), lambda: [clock() - 0.001, None]) == clock()
    assert pacer.pacing == 0
    pacer.reset()
    assert pacer.pacing == 1 and pacer.answered == 0


def test_setpoints_are_sampled_on_the_sync_grid_never_backwards():
    clock = SimClock()
    pacer = SyncPacing([0x181], PERIOD, clock)
    assert pacer.sample_time(100.0) == 100.0
    assert pacer.sample_time(100.013) == pytest.approx(100.0 + PERIOD)  # one period on
    assert pacer.sample_time(100.0125) == pytest.approx(100.0 + 2 * PERIOD)  # never less
    assert pacer.sample_time(101.0) == 101.0  # after a long gap: anew
