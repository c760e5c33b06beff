"""
Speed and accuracy of the core path follower, and of the SQP baseline on the same feed.

Every run starts with the body straight on the feed axis and the tip at the path's start and
feeds by one sampling interval per step (the paper's set-up) until the follower stops. Only
`PathFollower.step` is timed (time.perf_counter, after a warm-up run); the deviations are
measured afterwards against the scenario's dense ideal path (metrics.PathDistance).
"""

import gc
import math
import time

import numpy as np

from snake_path_follower.core import PathFollower, scenarios, SnakeModel
from snake_path_follower.core.follower import INTERPOLATIONS
from snake_path_follower.tools.bench.metrics import deviation_summary, PathDistance, time_summary

# The paper's manipulator and its S-bend set-up (doc: shared/notes/paper-targets.md).
LINK_LENGTH = 0.185
N_SECTIONS = 6
JOINT_LIMIT = math.radians(30.0)
TOLERANCE = math.radians(0.01)
INTERVAL = 0.005
SCENARIO_NAMES = ('s_bend', 'conic_helix')
# Untimed steps before the timed runs: a whole 5 mm S-bend run, a fraction of the long ones.
WARMUP_STEPS = 300


class Scenario:
    """A benchmark case: the dense ideal path, the snake, and the sampling interval."""

    def __init__(self, name, dense, link_lengths, joint_limit, interval):
        """Bundle the case; the target points are the dense path resampled at `interval`."""
        self.name = name
        self.dense = dense
        self.model = SnakeModel(np.asarray(link_lengths, dtype=float), joint_limit)
        self.link_lengths = np.asarray(link_lengths, dtype=float)
        self.joint_limit = joint_limit
        self.interval = interval
        self.targets = dense.resample(interval)
        self._distance = None

    @property
    def distance(self):
        """Distance from the dense path plus the feed axis (built on first use)."""
        if self._distance is None:
            behind = 2.0 * float(np.sum(self.link_lengths)) + 0.1
            self._distance = PathDistance(np.asarray(self.dense.points), behind)
        return self._distance


def paper_scenario(name, interval=INTERVAL):
    """Return the paper's 6 x 185 mm snake, 30 deg limits, on one of the core's ideal paths."""
    dense = scenarios.SCENARIOS[name]()
    return Scenario(name, dense, [LINK_LENGTH] * N_SECTIONS, JOINT_LIMIT, interval)


def scaled_s_bend(n_sections, binding=False, interval=INTERVAL):
    """
    Return an S-bend sized for an n-section snake of 185 mm links.

    gentle (default): radius 75 mm * n (450 mm for 6 sections), the 30 deg limit: every joint
        of the unlimited body bends by 2 asin(L / 2R) = 23.7 deg, so the limits are checked
        every step but never bind, and the path fits the snake's reach for every n.
    binding: the paper's S-bend scaled by n / 6 with the limit scaled as 30 deg * 6 / n, so
        the limits bind as they do in the paper's case (the repositioning iterations are then
        part of the cost).
    """
    if binding:
        scale = n_sections / N_SECTIONS
        dense = scenarios.s_bend(radius=scenarios.S_BEND_RADIUS * scale)
        return Scenario(f's_bend x{scale:g}, limit / {scale:g}', dense,
                        [LINK_LENGTH] * n_sections, JOINT_LIMIT / scale, interval)
    radius = 0.075 * n_sections
    return Scenario(f's_bend R={radius:g}', scenarios.s_bend(radius=radius),
                    [LINK_LENGTH] * n_sections, JOINT_LIMIT, interval)


def run_follower(scenario, *, interpolation='triangle', use_joint_limits=True, repeats=1,
                 max_steps=None, time_budget_s=None, warmup=True, own_deviation=False):
    """
    Feed the follower along the scenario; return (figures dict, base displacements, points).

    repeats: timed runs whose step times are pooled (the points are from the last one).
    max_steps / time_budget_s: stop a run early (then `complete` is False in the figures).
    own_deviation: also read the follower's own tip deviation (measured lazily, untimed).
    """
    def new_follower():
        return PathFollower(scenario.model, scenario.targets, interpolation=interpolation,
                            use_joint_limits=use_joint_limits, tolerance=TOLERANCE,
                            reference=scenario.dense)

    limit_steps = max_steps if max_steps is not None else 10 ** 9
    if warmup:
        # Untimed steps of the same case first (caches, lazy set-up, CPU clock ramp-up).
        follower = new_follower()
        warm_started = time.perf_counter()
        for _ in range(min(limit_steps, WARMUP_STEPS)):
            if follower.done or (time_budget_s is not None
                                 and time.perf_counter() - warm_started > time_budget_s):
                break
            follower.step(scenario.interval)
    step_times = []
    for _ in range(max(1, repeats)):
        follower = new_follower()
        feed = []
        points = []
        iterations = []
        converged = []
        own_tip = []
        started = time.perf_counter()
        while not follower.done and len(feed) < limit_steps:
            before = time.perf_counter()
            arrangement = follower.step(scenario.interval)
            step_times.append(time.perf_counter() - before)
            feed.append(arrangement.base_displacement)
            points.append(np.array(arrangement.points, dtype=float))
            iterations.append(int(arrangement.iterations))
            converged.append(bool(arrangement.converged))
            if own_deviation:
                own_tip.append(float(arrangement.tip_deviation))
            if time_budget_s is not None and time.perf_counter() - started > time_budget_s:
                break
    figures = {
        'scenario': scenario.name,
        'n_sections': int(len(scenario.link_lengths)),
        'target_points': int(len(scenario.targets.points)),
        'interpolation': interpolation,
        'joint_limits': bool(use_joint_limits),
        'steps': len(feed),
        'complete': bool(follower.done),
        'stop_reason': str(follower.stop_reason),
        'time_per_step': time_summary(step_times),
        'iterations_total': int(sum(iterations)),
        'iterations_max': int(max(iterations, default=0)),
        'all_converged': bool(all(converged)),
        'follower_tip_deviation_max_mm': 1e3 * max(own_tip) if own_tip else None,
    }
    return figures, feed, points


# The SQP variants: (formulation, gradients, label, role). 'paper' is the paper's own
# formulation, the baseline the targets (and the paper's 2000 x / 50 x) refer to; the
# other two are stronger optimisers of a smooth objective, kept so the margin is visible.
SQP_VARIANTS = {
    'paper': ('paper', 'numeric', "SQP paper's form: max dist + w tip, finite diff", 'issue'),
    'numeric': ('sum_squares', 'numeric', 'SQP sum of squares, finite diff', 'stronger'),
    'analytic': ('sum_squares', 'analytic', 'SQP sum of squares, exact gradients',
                 'strongest'),
}
# Untimed steps on a copy before a timed SQP run (one for the slow paper form: it is only to
# load the code paths, and each step of it costs about half a second).
SQP_WARMUP_STEPS = {'paper': 1, 'numeric': 3, 'analytic': 3}


def run_sqp(scenario, feed, *, variant='analytic', max_steps=None, use_joint_limits=True):
    """
    Run an SQP baseline through the same base displacements; return its figures dict.

    variant: a key of SQP_VARIANTS. max_steps: run only the first max_steps steps of the feed
    (warm-started as in the full run; `complete` is then False and `feed_steps` says of how
    many).
    """
    from snake_path_follower.tools.bench.sqp_baseline import PaperSqpFollower, SqpFollower

    formulation, gradients, label, role = SQP_VARIANTS[variant]

    def new_follower():
        targets = np.asarray(scenario.targets.points)
        if formulation == 'paper':
            return PaperSqpFollower(scenario.link_lengths, scenario.joint_limit, targets,
                                    use_joint_limits=use_joint_limits)
        return SqpFollower(scenario.link_lengths, scenario.joint_limit, targets,
                           gradients=gradients, use_joint_limits=use_joint_limits)

    sqp = new_follower()
    steps = feed if max_steps is None else feed[:max_steps]
    # Warm-up on a copy, so that the timed run starts from the straight body as ours does.
    warm = new_follower()
    for base in steps[:SQP_WARMUP_STEPS[variant]]:
        warm.step(base)
    step_times = []
    points = []
    iterations = []
    evaluations = []
    failures = 0
    for base in steps:
        before = time.perf_counter()
        result = sqp.step(base)
        step_times.append(time.perf_counter() - before)
        points.append(result.points)
        iterations.append(result.iterations)
        evaluations.append(result.evaluations)
        failures += 0 if result.success else 1
    figures = {
        'method': label,
        'variant': variant,
        'role': role,
        'formulation': formulation,
        'scenario': scenario.name,
        'gradients': gradients,
        'joint_limits': bool(use_joint_limits),
        'steps': len(steps),
        'feed_steps': len(feed),
        'complete': len(steps) == len(feed),
        'time_per_step': time_summary(step_times),
        'iterations_total': int(sum(iterations)),
        'iterations_max': int(max(iterations, default=0)),
        'evaluations_median': float(np.median(evaluations)) if evaluations else None,
        'failed_solves': int(failures),
    }
    figures.update(deviation_summary(scenario.distance, points))
    return figures


def core_suite(scenario_names=SCENARIO_NAMES, interpolations=INTERPOLATIONS, repeats=3,
               max_steps=None):
    """
    Every scenario x limits on/off x interpolation; return (rows, feeds of the limited runs).

    feeds: {scenario name: (Scenario, base displacements, our joint points per step)} of the
    first interpolation's run with limits, the feed the SQP baselines follow.
    """
    rows = []
    feeds = {}
    for name in scenario_names:
        scenario = paper_scenario(name)
        for use_limits in (True, False):
            for interpolation in interpolations:
                figures, feed, points = run_follower(
                    scenario, interpolation=interpolation, use_joint_limits=use_limits,
                    repeats=repeats, max_steps=max_steps, own_deviation=True)
                figures.update(deviation_summary(scenario.distance, points))
                rows.append(figures)
                if use_limits and interpolation == interpolations[0]:
                    feeds[name] = (scenario, feed, points)
    return rows, feeds


def baseline_suite(core_rows, feeds, gradients=('analytic', 'numeric', 'paper'),
                   max_steps=None, step_caps=None):
    """
    SQP on the same feed as our limited runs; speed-up and accuracy ratios in the same run.

    gradients: the SQP_VARIANTS to run (named so for the --sqp option). max_steps caps every
    variant's steps; step_caps ({variant: steps}) caps single variants further.
    """
    comparisons = []
    sqp_rows = []
    for name, (scenario, feed, our_points) in feeds.items():
        ours = _find(core_rows, name, True)
        plain = _find(core_rows, name, False)
        for kind in gradients:
            caps = [c for c in (max_steps, (step_caps or {}).get(kind)) if c is not None]
            sqp = run_sqp(scenario, feed, variant=kind, max_steps=min(caps) if caps else None)
            sqp_rows.append(sqp)
            # The accuracy ratios compare the same steps: ours over the SQP's subset if it
            # ran only the first steps (the path's start is easier than its bends).
            ours_same = (ours if sqp['complete'] else
                         deviation_summary(scenario.distance, our_points[:sqp['steps']]))
            comparisons.append({
                'scenario': name,
                'baseline': sqp['method'],
                'variant': kind,
                'role': sqp['role'],
                'issue_baseline': sqp['role'] == 'issue',
                'ours': f"PF with limits ({ours['interpolation']})",
                'speedup': _ratio(sqp['time_per_step']['median_ms'],
                                  ours['time_per_step']['median_ms']),
                'steps_compared': sqp['steps'],
                'ours_tip_deviation_max_mm': ours_same['tip_deviation_max_mm'],
                'ours_body_deviation_max_mm': ours_same['body_deviation_max_mm'],
                'tip_accuracy_ratio': _ratio(sqp['tip_deviation_max_mm'],
                                             ours_same['tip_deviation_max_mm']),
                'envelope_ratio': _ratio(sqp['body_deviation_max_mm'],
                                         ours_same['body_deviation_max_mm']),
                'plain_time_median_ms': plain['time_per_step']['median_ms'],
                'limits_overhead': _ratio(ours['time_per_step']['median_ms'],
                                          plain['time_per_step']['median_ms']),
            })
    return sqp_rows, comparisons


def _find(rows, scenario, limits):
    """Return the first core row of a scenario with/without limits."""
    for row in rows:
        if row['scenario'] == scenario and row['joint_limits'] == limits:
            return row
    raise KeyError(f'no core row for {scenario} limits={limits}')


def _ratio(numerator, denominator):
    """Return numerator / denominator; None if either is missing or the denominator is 0."""
    if numerator is None or denominator is None or not denominator > 0.0:
        return None
    return float(numerator) / float(denominator)


# ---------------------------------------------------------------- bounded steps on hard paths

def hard_cases(random_seeds=(1, 2, 3)):
    """Return [(name, dense path)]: the paths too tight to follow that bound a step's time."""
    from snake_path_follower.core import hard_paths

    cases = [('u_turn r=10 mm', hard_paths.u_turn()),
             ('conic helix from t=0', hard_paths.conic_helix_t0()),
             ('zig-zag 90 deg / 20 mm', hard_paths.zig_zag()),
             ('reversing', hard_paths.reversing())]
    cases += [(f'random, curvature <= 40 /m (seed {seed})',
               hard_paths.random_curvy(seed, max_curvature=40.0)) for seed in random_seeds]
    return cases


def step_time_suite(repeats=3):
    """
    Worst-case and median time of one step, on the S-bend and on paths too tight to follow.

    Two rows per path: `core` times PathFollower.step over the whole feed stroke (so the
    bounded fallback of the steps past the point where the planner stops is timed too);
    `planner` times PlannerSession.step (the step, the checks, the stop with its report and
    one hold) until the session stops, as the node runs it. After a warm-up run, `repeats`
    runs (the steps are deterministic, the same in every run): `max_ms` is the slowest step
    of all runs (with whatever the machine did meanwhile), `worst_step_ms` the slowest step's
    best time over the runs (the work it takes).
    """
    from snake_path_follower.planning.planner_session import PlannerConfig, PlannerSession

    model = SnakeModel([LINK_LENGTH] * N_SECTIONS, JOINT_LIMIT)
    rows = []
    gc.collect()
    gc.freeze()
    for name, dense in [('s_bend', scenarios.s_bend())] + hard_cases():
        targets = dense.resample(INTERVAL)
        runs = {'core': [], 'planner': []}
        stops = {}
        for run in range(repeats + 1):
            follower = PathFollower(model, targets, tolerance=TOLERANCE)
            times = []
            while not follower.done:
                before = time.perf_counter()
                follower.step(INTERVAL)
                times.append(time.perf_counter() - before)
            stops['core'] = follower.stop_reason
            session = PlannerSession(PlannerConfig())
            session.submit_path(np.asarray(targets.points))
            session_times = []
            while session.state == 'following':
                before = time.perf_counter()
                session.step()
                session_times.append(time.perf_counter() - before)
            before = time.perf_counter()
            session.step()  # one hold (blocked: velocity 0; done: nothing)
            session_times.append(time.perf_counter() - before)
            stops['planner'] = session.status().stop_reason or session.state
            if run:  # the first run warms up
                runs['core'].append(times)
                runs['planner'].append(session_times)
        for kind, timed in runs.items():
            count = min(len(t) for t in timed)
            table = 1e3 * np.array([t[:count] for t in timed])
            rows.append({'path': name, 'kind': kind, 'steps': count,
                         'median_ms': float(np.median(table)),
                         'worst_step_ms': float(table.min(axis=0).max()),
                         'max_ms': float(table.max()), 'stop': stops[kind]})
    gc.unfreeze()
    return rows
