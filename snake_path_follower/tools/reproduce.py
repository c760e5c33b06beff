"""
Reproduce the paper's simulation figures (Tables 1-4) with the core path follower.

Runs the S-bend exactly as doc/paper-targets defines it (6 x 185 mm, 30 deg, delta 0.01 deg,
5 mm equal-chord target points, feed step = sampling interval, from the straight body with
its tip at the origin to the tip on the last target point) and the conic helix (eq 20, placed
as core/scenarios.py says), with both interpolations, with and without joint limits, and the
tolerance sweep of Table 4. Every figure is measured against the IDEAL curve (0.1 mm
polyline), not against the 5 mm target points:

    tip_deviation_mm     largest distance of the tip from the ideal path over all steps
    envelope_width_mm    largest distance of any body point (16 samples per link) from it
    max_rotation_deg     largest bending angle of any joint over all steps
    iterations           total repeated passes (section 3.5's while loop) over all steps,
                         as the paper counts them (0 for a step needing no repositioning)
    steps                steps until the tip is on the path's end
    time_per_step_ms     median wall time of one step (the arrangement alone; this machine,
                         CPython; the paper's is MATLAB on an i7-8700, total / steps)

Usage: python -m snake_path_follower.tools.reproduce [--json] [--quick] [--scenario NAME]
"""

import argparse
import json
import math
import statistics
import sys
import time

from snake_path_follower.core import PathFollower, scenarios, SnakeModel

SAMPLING = 0.005
LINK = 0.185
SECTIONS = 6
LIMIT_DEG = 30.0
TOLERANCE_DEG = 0.01

# (key, label, interpolation, use_joint_limits)
METHODS = (
    ('plain', 'PF without limits (triangle)', 'triangle', False),
    ('plain_proportional', 'PF without limits (proportional)', 'proportional', False),
    ('triangle', 'PF with limits (trigonometry)', 'triangle', True),
    ('proportional', 'PF with limits (proportional)', 'proportional', True),
)

# The paper's figures (None: not given). S-bend: Tables 1 and 3; helix: Table 2.
PAPER = {
    's_bend': {
        'plain': {'tip_deviation_mm': 0.020, 'envelope_width_mm': 15.4,
                  'max_rotation_deg': 35.92, 'iterations': None, 'time_per_step_ms': 0.06},
        'plain_proportional': {},
        'triangle': {'tip_deviation_mm': 0.026, 'envelope_width_mm': 32.18,
                     'max_rotation_deg': 29.99, 'iterations': 305, 'time_per_step_ms': 0.10},
        'proportional': {'iterations': 357, 'time_per_step_ms': 0.11},
    },
    'conic_helix': {
        'plain': {'tip_deviation_mm': 0.031, 'envelope_width_mm': 27.14,
                  'max_rotation_deg': 38.15},
        'plain_proportional': {},
        'triangle': {'tip_deviation_mm': 0.031, 'envelope_width_mm': 35.97,
                     'max_rotation_deg': 29.99},
        'proportional': {},
    },
}
# Table 4: total iterations of the trigonometry method on the S-bend against delta (deg).
TABLE_4 = ((1.0, 99), (0.5, 132), (0.1, 202), (0.05, 228), (0.01, 305), (0.005, 351),
           (0.001, 1567))
QUICK_TOLERANCES = (1.0, 0.1, 0.01)
FIELDS = ('tip_deviation_mm', 'envelope_width_mm', 'max_rotation_deg', 'iterations', 'steps',
          'time_per_step_ms')


def paper_model():
    """Return the paper's manipulator: 6 sections of 185 mm, 30 deg cone limits."""
    return SnakeModel([LINK] * SECTIONS, math.radians(LIMIT_DEG))


def run_method(ideal, target, interpolation, use_joint_limits, tolerance_deg=TOLERANCE_DEG,
               max_iterations=2000):
    """Follow `target` to its end and return the figures against `ideal` (a dict)."""
    follower = PathFollower(paper_model(), target, interpolation=interpolation,
                            use_joint_limits=use_joint_limits,
                            tolerance=math.radians(tolerance_deg),
                            max_iterations=max_iterations, reference=ideal)
    arrangements = []
    times = []
    clock = time.perf_counter
    step = follower.step
    while not follower.done:
        started = clock()
        arrangement = step(SAMPLING)
        times.append(clock() - started)
        arrangements.append(arrangement)
    # The deviations are measured when read, outside the timed steps.
    return {
        'tip_deviation_mm': 1e3 * max(a.tip_deviation for a in arrangements),
        'envelope_width_mm': 1e3 * max(a.body_deviation for a in arrangements),
        'max_rotation_deg': math.degrees(max(float(a.bending.max()) for a in arrangements)),
        'iterations': sum(a.iterations - 1 for a in arrangements),
        'steps': len(arrangements),
        'time_per_step_ms': 1e3 * statistics.median(times),
        'time_per_step_mean_ms': 1e3 * statistics.fmean(times),
        'converged': all(a.converged for a in arrangements),
        'stop_reason': follower.stop_reason,
        'final_tip_arc_length_m': float(arrangements[-1].tip_arc_length),
        'path_length_m': target.length,
    }


def run(scenario_names=('s_bend', 'conic_helix'), quick=False):
    """Return every figure (and the paper's beside it) as a JSON-ready dict."""
    result = {'settings': {
        'sections': SECTIONS, 'link_length_m': LINK, 'joint_limit_deg': LIMIT_DEG,
        'tolerance_deg': TOLERANCE_DEG, 'sampling_m': SAMPLING, 'feed_step_m': SAMPLING,
        'ideal_spacing_m': scenarios.IDEAL_SPACING}, 'scenarios': {}}
    for name in scenario_names:
        ideal = scenarios.SCENARIOS[name]()
        target = ideal.resample(SAMPLING)
        methods = {}
        for key, label, interpolation, limits in METHODS:
            figures = run_method(ideal, target, interpolation, limits)
            figures['label'] = label
            figures['paper'] = PAPER.get(name, {}).get(key, {})
            methods[key] = figures
        result['scenarios'][name] = {'path_length_m': ideal.length,
                                     'target_points': len(target), 'methods': methods}
    if 's_bend' in scenario_names:
        ideal = scenarios.s_bend()
        target = ideal.resample(SAMPLING)
        sweep = []
        for tolerance, paper in TABLE_4:
            if quick and tolerance not in QUICK_TOLERANCES:
                continue
            figures = run_method(ideal, target, 'triangle', True, tolerance_deg=tolerance)
            sweep.append({'tolerance_deg': tolerance, 'iterations': figures['iterations'],
                          'paper_iterations': paper,
                          'max_rotation_deg': figures['max_rotation_deg'],
                          'time_per_step_ms': figures['time_per_step_ms']})
        result['tolerance_sweep'] = sweep
    return result


def _cell(value, digits):
    if value is None:
        return '-'
    if isinstance(value, int):
        return str(value)
    return f'{value:.{digits}f}'


DIGITS = {'tip_deviation_mm': 3, 'envelope_width_mm': 2, 'max_rotation_deg': 2,
          'iterations': 0, 'steps': 0, 'time_per_step_ms': 3}


def format_table(result):
    """Return the figures as readable text: the paper's beside ours, for every cell."""
    lines = []
    for name, scenario in result['scenarios'].items():
        lines.append(f'== {name}: {scenario["path_length_m"]:.4f} m, '
                     f'{scenario["target_points"]} target points ==')
        header = f'{"method":34s}' + ''.join(f'{f:>24s}' for f in FIELDS)
        lines.append(header)
        lines.append(f'{"":34s}' + ''.join(f'{"paper / ours":>24s}' for _ in FIELDS))
        for figures in scenario['methods'].values():
            row = f'{figures["label"]:34s}'
            for field in FIELDS:
                ours = _cell(figures[field], DIGITS[field])
                paper = _cell(figures['paper'].get(field), DIGITS[field])
                row += f'{paper + " / " + ours:>24s}'
            if not figures['converged']:
                row += '  (not converged)'
            lines.append(row)
        lines.append('')
    if 'tolerance_sweep' in result:
        lines.append('== Table 4: S-bend, trigonometry with limits, iterations vs tolerance ==')
        lines.append(f'{"delta (deg)":>12s}{"paper":>10s}{"ours":>10s}{"max angle (deg)":>18s}'
                     f'{"ms/step":>10s}')
        for row in result['tolerance_sweep']:
            lines.append(f'{row["tolerance_deg"]:>12g}{row["paper_iterations"]:>10d}'
                         f'{row["iterations"]:>10d}{row["max_rotation_deg"]:>18.4f}'
                         f'{row["time_per_step_ms"]:>10.3f}')
        lines.append('')
    lines.append("Times: median per step, this machine (CPython); the paper's: MATLAB, "
                 'i7-8700. Deviations against the ideal curve (0.1 mm polyline).')
    return '\n'.join(lines)


def main(argv=None):
    """Run the reproduction and print the table (or JSON with --json)."""
    parser = argparse.ArgumentParser(
        prog='reproduce', description="Reproduce the paper's figures (Tables 1-4).")
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--quick', action='store_true',
                        help=f'Table 4 at {QUICK_TOLERANCES} deg only')
    parser.add_argument('--scenario', action='append', choices=('s_bend', 'conic_helix'),
                        help='run only this scenario (repeatable; default: both)')
    args = parser.parse_args(argv)
    names = tuple(args.scenario) if args.scenario else ('s_bend', 'conic_helix')
    result = run(names, quick=args.quick)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write('\n')
    else:
        print(format_table(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
