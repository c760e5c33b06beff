"""
Benchmark suite: `python -m snake_path_follower.tools.bench` (installed as `bench`).

Runs, in one process and one run (so every ratio compares numbers measured side by side):
    core        the path follower on the paper's S-bend and conic helix, with/without limits,
                both interpolations: time per step, deviations, max angle, iterations
    baselines   the paper's numerical method (one SLSQP solve per step) on the same feed, in
                its own formulation (max joint distance + weighted tip distance, finite
                differences: the issue's baseline) and in two stronger ones (summed squares,
                finite differences / exact gradients)
    scaling     time per step against sections (6..96) and target points (20..20 000)
    safety      worst-case and median step time on the S-bend and on paths too tight to
                follow (core step; planner step with its checks), and a 100 000-pose path
                accepted during a motion (time to accept, how late the steps ran meanwhile)
    ros_loop    the real nodes in mock mode: Path -> first command latency, planner compute,
                joint_states period and jitter, CAN frames and bus load, peak RSS
and prints tables (or JSON with --json) with the issue's targets marked pass / MISS.
--quick keeps the whole run under a minute (the paper-form SQP, about 0.5 s a step, then runs
only the first steps of the feed). scipy is needed here only, never by the core.
"""

import argparse
import datetime
import json
import platform
import sys

SQP_VARIANTS = ['paper', 'numeric', 'analytic']
FULL = {
    'repeats': 3, 'sections': [6, 12, 24, 48, 96], 'points': [20, 50, 200, 2000, 20000],
    'scaling_budget_s': None, 'sqp': list(SQP_VARIANTS), 'sqp_steps': None,
    'sqp_paper_steps': None, 'ros_duration_s': 60.0, 'latency_trials': 10,
    'sqp_scenarios': None, 'safety_repeats': 3, 'large_path_trials': 3,
}
QUICK = {
    'repeats': 2, 'sections': [6, 12, 24, 48, 96], 'points': [20, 200, 2000, 20000],
    'scaling_budget_s': 0.8, 'sqp': list(SQP_VARIANTS), 'sqp_steps': None,
    'sqp_paper_steps': 12, 'ros_duration_s': 8.0, 'latency_trials': 3,
    'sqp_scenarios': ['s_bend'], 'safety_repeats': 1, 'large_path_trials': 1,
}


def parse_args(argv):
    """Command-line options; --quick picks the short defaults, the others override them."""
    parser = argparse.ArgumentParser(prog='bench', description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true', help='a run of under a minute')
    parser.add_argument('--json', action='store_true', help='print JSON instead of tables')
    parser.add_argument('--output', help='also write the JSON results to this file')
    parser.add_argument('--scenarios', nargs='+', default=['s_bend', 'conic_helix'])
    parser.add_argument('--interpolations', nargs='+', default=['triangle', 'proportional'],
                        choices=['triangle', 'proportional'])
    parser.add_argument('--repeats', type=int, help='timed runs per core case (pooled)')
    parser.add_argument('--max-steps', type=int, help='cap the steps of every core run')
    parser.add_argument('--sections', type=int, nargs='*', help='section counts to scale over')
    parser.add_argument('--points', type=int, nargs='*', help='target point counts')
    parser.add_argument('--scaling-budget', type=float, dest='scaling_budget_s',
                        help='seconds per sections run (stops early, marked incomplete)')
    parser.add_argument('--sqp', nargs='*', choices=SQP_VARIANTS,
                        help="SQP variants to run: the paper's formulation, summed squares "
                             'with finite differences / exact gradients (none: skip them)')
    parser.add_argument('--sqp-steps', type=int, help='cap the steps of every SQP variant')
    parser.add_argument('--sqp-paper-steps', type=int,
                        help="cap the steps of the paper's SQP (default: all; --quick: 12)")
    parser.add_argument('--sqp-scenarios', nargs='*',
                        help='scenarios the SQP baseline runs on (default: all; --quick: s_bend)')
    parser.add_argument('--skip-ros', action='store_true', help='leave out the ROS loop')
    parser.add_argument('--skip-safety', action='store_true',
                        help='leave out the hard-path step times and the large path')
    parser.add_argument('--ros-duration', type=float, dest='ros_duration_s',
                        help='seconds of joint_states to record')
    parser.add_argument('--latency-trials', type=int, help='Paths sent for the latency')
    args = parser.parse_args(argv)
    defaults = QUICK if args.quick else FULL
    for key, value in defaults.items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    return args


def run(args):
    """Run the selected parts; return the results dict (every section always present)."""
    import numpy as np

    from snake_path_follower.tools.bench import core_bench, report, scaling

    results = {'meta': _meta(args, np)}
    core_rows, feeds = core_bench.core_suite(args.scenarios, args.interpolations,
                                             repeats=args.repeats, max_steps=args.max_steps)
    results['core'] = core_rows
    if args.sqp_scenarios is not None:
        feeds = {name: run for name, run in feeds.items() if name in args.sqp_scenarios}
    if args.sqp:
        results['sqp'], results['comparisons'] = core_bench.baseline_suite(
            core_rows, feeds, gradients=args.sqp, max_steps=args.sqp_steps,
            step_caps={'paper': args.sqp_paper_steps})
    else:
        results['sqp'], results['comparisons'] = [], []
    sections_rows, exponents = scaling.sections_scaling(
        args.sections, time_budget_s=args.scaling_budget_s) if args.sections else ([], {})
    # The target-point runs always go to the end of the path (a budget would time only their
    # first, straight part: a different mix of steps for every count).
    points_rows, spread = scaling.points_scaling(args.points) if args.points else ([], None)
    results['scaling'] = {
        'sections': sections_rows,
        'sections_exponent': exponents,
        'points': points_rows,
        'points_spread': spread,
    }
    if args.skip_safety:
        results['safety'] = {'skipped': '--skip-safety'}
    else:
        from snake_path_follower.tools.bench import large_path
        results['safety'] = {
            'step_times': core_bench.step_time_suite(repeats=args.safety_repeats),
            'large_path': large_path.measure(trials=args.large_path_trials)}
    from snake_path_follower.tools.bench import ros_loop
    if args.skip_ros:
        results['ros_loop'] = ros_loop.empty_result('--skip-ros')
    else:
        results['ros_loop'] = ros_loop.measure(duration_s=args.ros_duration_s,
                                               latency_trials=args.latency_trials)
    results['targets'] = report.evaluate_targets(results)
    return results


def _meta(args, np):
    """Where and how the numbers were measured."""
    import scipy

    return {
        'date': datetime.datetime.now().isoformat(timespec='seconds'),
        'python': platform.python_version(),
        'numpy': np.__version__,
        'scipy': scipy.__version__,
        'machine': platform.machine(),
        'processor': platform.processor() or platform.machine(),
        'quick': bool(args.quick),
    }


def main(argv=None):
    """Entry point of `bench` / `python -m snake_path_follower.tools.bench`; returns 0."""
    from snake_path_follower.tools.bench import report

    args = parse_args(sys.argv[1:] if argv is None else argv)
    results = run(args)
    if args.output:
        with open(args.output, 'w', encoding='utf-8') as stream:
            json.dump(results, stream, indent=2)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(report.render(results))
    return 0
