"""
The demo's verdict: OK only when the run did everything a healthy run does.

A run is OK when the planner reached done, every command and every measurement stayed within
the joint limit, the simulated robot tracked the commands, and the encoders were read on
time. Otherwise the verdict lists each check that failed with its figure and its threshold.

The thresholds are generous: a healthy run on a quiet machine tracks to about 0.03 deg RMS
and 1 deg max with a 2 ms p99 encoder jitter, and a busy 2-core machine (twice the work it
has cores for) stays well inside them. What they catch is a run that did not follow: drives
that lag by many steps, a bridge that no longer keeps its cycle (the 57 ms mean period, 274 ms
p99 jitter and 23 deg tracking error of an overloaded run all fail).
"""

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Thresholds:
    """What a run must stay within to be OK (angles in deg, times in ms)."""

    # Measured joint angles against the commands delayed by the lag that fits best.
    tracking_rms_deg: float = 2.0
    tracking_max_deg: float = 12.0
    # joint_states period: the mean within this fraction of nominal, and its p99 jitter.
    encoder_period_ms: float = 50.0
    encoder_period_tolerance: float = 0.10
    encoder_jitter_p99_ms: float = 100.0
    # How far a measured pose may pass the joint limit (commands never may): the three drives
    # of a section lag independently, so while they catch up after a late control cycle the
    # joint their cables make can lie a little outside the cone (0.12 deg seen on a machine
    # at load 6); a wrong cable model or a missing clamp shows whole degrees.
    measured_limit_margin_deg: float = 0.5

    def as_dict(self):
        return asdict(self)


def failures(summary, thresholds=Thresholds()):
    """Return what failed, one sentence each (empty: the run is OK)."""
    problems = []
    if not summary.get('reached_done'):
        problems.append(f"did not reach done (planner ended {summary.get('final_state')!r})")
    if not summary.get('steps'):
        problems.append('no joint commands were recorded')
    if not summary.get('within_limits', False):
        problems.append(
            f"beyond the joint limit of {summary.get('joint_limit_deg')} deg: commanded "
            f"{summary.get('max_commanded_bending_deg')}, measured "
            f"{summary.get('max_measured_bending_deg')} deg (measured may pass it by "
            f'{thresholds.measured_limit_margin_deg} deg)')
    problems += _tracking_failures(summary, thresholds)
    problems += _encoder_failures(summary, thresholds)
    return problems


def _tracking_failures(summary, thresholds):
    rms, worst = summary.get('tracking_error_deg_rms'), summary.get('tracking_error_deg_max')
    if rms is None or worst is None:
        return ['no tracking figures (no encoder readings while the snake moved)']
    problems = []
    if rms > thresholds.tracking_rms_deg:
        problems.append(f'tracking error {rms} deg RMS > {thresholds.tracking_rms_deg} deg')
    if worst > thresholds.tracking_max_deg:
        problems.append(f'tracking error {worst} deg max > {thresholds.tracking_max_deg} deg')
    return problems


def _encoder_failures(summary, thresholds):
    mean = summary.get('encoder_period_ms_mean')
    jitter = summary.get('encoder_period_jitter_ms_p99')
    if mean is None or jitter is None:
        return ['no encoder period (fewer than two joint_states while the snake moved)']
    problems = []
    nominal, tolerance = thresholds.encoder_period_ms, thresholds.encoder_period_tolerance
    if abs(mean - nominal) > tolerance * nominal:
        problems.append(f'encoder period {mean} ms mean, not within {tolerance:.0%} of '
                        f'{nominal} ms')
    if jitter > thresholds.encoder_jitter_p99_ms:
        problems.append(f'encoder period jitter {jitter} ms p99 > '
                        f'{thresholds.encoder_jitter_p99_ms} ms')
    return problems
