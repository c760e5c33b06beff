"""
The demo's verdict, on synthetic runs: OK only when done, within limits, tracking, on time.

Each run is made here as the bag would give it (commands every step, encoder readings every
50 ms) with one thing wrong at a time, and goes through the demo's own figures
(demo_report.summarise) into its verdict (demo_verdict.failures).
"""

import numpy as np
import pytest
from snake_path_follower.core.kinematics import joint_names
from snake_path_follower.tools import demo_report
from snake_path_follower.tools.demo_verdict import failures, Thresholds

LINKS = [0.185] * 6
LIMIT = np.radians(30.0)
NAMES = joint_names(6)


def yaw_angle(t):
    """Return a smooth bend of the yaw joints: at most 20 deg, 14 deg/s at its fastest."""
    return np.radians(20.0) * np.sin(0.7 * np.asarray(t))


def synthetic_run(lag=0.1, period=0.05, duration=10.0, measured=yaw_angle, gaps=(),
                  reached_done=True):
    """Commands every 50 ms; the robot's encoders follow `measured` delayed by `lag`."""
    run = demo_report.Run(reached_done=reached_done, final_state='done' if reached_done
                          else 'following', wall_time=duration,
                          path_points=np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    for t in np.arange(0.0, duration, 0.05):
        angles = np.zeros(12)
        angles[1::2] = yaw_angle(t)
        run.commands.append(t, NAMES, angles, np.zeros(12))
        run.feed.append(t, ['feed'], [0.005 * t / 0.05], [0.1])
    t, times = 0.0, []
    while t < duration + 0.5:
        times.append(t)
        t += period + (0.3 if len(times) in gaps else 0.0)
    for t in times:
        angles = np.zeros(12)
        angles[1::2] = measured(t - lag)
        run.measured.append(t, NAMES + ['feed'], list(angles) + [0.0], np.zeros(13))
    return run


def verdict(run):
    summary = demo_report.summarise(run, LINKS, LIMIT)
    return summary, summary['failures']


def test_a_run_that_tracks_on_time_is_ok():
    summary, problems = verdict(synthetic_run())
    assert problems == [] and summary['ok']
    assert summary['tracking_lag_ms'] == pytest.approx(100.0, abs=5.0)
    assert summary['tracking_error_deg_rms'] < 0.05
    assert summary['encoder_period_ms_mean'] == pytest.approx(50.0, abs=0.01)


def test_a_lag_beyond_three_command_periods_is_still_fitted():
    # At the demo's speed-up 4 a step is 50 ms, but the encoders still sample every 50 ms and
    # a loaded machine delays the control cycle: 200 ms of lag must be found, not taken as
    # tracking error (a fresh-clone CI run at load 5.5 failed so, its fit stuck at 150 ms).
    summary, problems = verdict(synthetic_run(lag=0.2))
    assert problems == []
    assert summary['tracking_lag_ms'] == pytest.approx(200.0, abs=5.0)
    assert summary['tracking_error_deg_rms'] < 0.05


def test_not_reaching_done_fails():
    summary, problems = verdict(synthetic_run(reached_done=False))
    assert not summary['ok']
    assert problems == ["did not reach done (planner ended 'following')"]


def test_a_robot_that_does_not_follow_fails_on_rms_and_max():
    summary, problems = verdict(synthetic_run(measured=lambda t: 0.2 * yaw_angle(t)))
    assert not summary['ok']
    assert any('deg RMS >' in p for p in problems)
    assert any('deg max >' in p for p in problems)


def test_a_stall_fails_on_the_max_error_alone():
    # The encoders freeze for 1 s at the fastest part of the bend, then catch up: too
    # short to lift the RMS over its threshold, caught by the max.
    def stalled(t):
        t = np.asarray(t, dtype=float)
        return yaw_angle(np.where((t > 4.0) & (t < 5.0), 4.0, t))
    summary, problems = verdict(synthetic_run(measured=stalled))
    assert summary['tracking_error_deg_max'] > Thresholds().tracking_max_deg
    assert len(problems) == 1 and 'deg max >' in problems[0]


def test_a_slow_encoder_period_fails():
    summary, problems = verdict(synthetic_run(period=0.0574))
    assert summary['encoder_period_ms_mean'] == pytest.approx(57.4, abs=0.1)
    assert any('encoder period 57.4' in p and 'not within 10%' in p for p in problems)


def test_late_encoder_readings_fail_on_the_p99_jitter():
    # Four readings come 300 ms late: whatever the mean, the p99 jitter shows them.
    summary, problems = verdict(synthetic_run(gaps=(40, 90, 140, 190)))
    assert summary['encoder_period_jitter_ms_p99'] > 100.0
    assert any('jitter' in p and '> 100.0 ms' in p for p in problems)


def test_a_command_beyond_the_joint_limit_fails():
    run = synthetic_run()
    run.commands.positions[10][1] = np.radians(31.0)
    summary, problems = verdict(run)
    assert not summary['within_limits']
    assert any('beyond the joint limit' in p for p in problems)


def test_a_measured_pose_may_pass_the_limit_by_the_margin_not_more():
    # Every yaw joint bends to 29.9 deg; the measurement peaks a little, then a lot, beyond.
    def bend_to(peak_deg):
        return lambda t: np.radians(29.9) + np.radians(peak_deg - 29.9) * np.exp(
            -((np.asarray(t) - 5.0) / 0.2) ** 2)
    run = synthetic_run(measured=bend_to(30.2))
    for row in run.commands.positions:
        row[1::2] = [np.radians(29.9)] * 6
    summary, problems = verdict(run)
    assert summary['within_limits'] and not any('joint limit' in p for p in problems)
    run.measured = synthetic_run(measured=bend_to(31.0)).measured
    summary, problems = verdict(run)
    assert summary['max_measured_bending_deg'] == pytest.approx(31.0, abs=0.01)
    assert not summary['within_limits']
    assert any('beyond the joint limit of 30.0 deg' in p for p in problems)


def test_missing_figures_are_failures_not_passes():
    assert failures({'reached_done': True, 'steps': 10, 'within_limits': True}) == [
        'no tracking figures (no encoder readings while the snake moved)',
        'no encoder period (fewer than two joint_states while the snake moved)']
    summary, problems = verdict(demo_report.Run(reached_done=True, final_state='done'))
    assert not summary['ok'] and 'no joint commands were recorded' in problems


def test_thresholds_are_the_documented_ones():
    # README, section "The demo's verdict", quotes these numbers.
    assert Thresholds() == Thresholds(tracking_rms_deg=2.0, tracking_max_deg=12.0,
                                      encoder_period_ms=50.0, encoder_period_tolerance=0.10,
                                      encoder_jitter_p99_ms=100.0,
                                      measured_limit_margin_deg=0.5)
