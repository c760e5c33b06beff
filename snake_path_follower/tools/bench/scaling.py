"""
How the follower's cost per step grows with the number of sections and of target points.

Sections: an S-bend sized to the snake (core_bench.scaled_s_bend: gentle, so the limits are
checked but do not bind, and binding, where they do), 5 mm targets and feed.
Target points: the paper's S-bend and snake, the path sampled into N points, feed = interval
(as in the paper), so every step moves the body by one sampling interval.
"""

import math

import numpy as np

from snake_path_follower.tools.bench.core_bench import paper_scenario, run_follower, scaled_s_bend

SECTION_COUNTS = (6, 12, 24, 48, 96)
POINT_COUNTS = (20, 200, 2000, 20000)
# The range over which the cost per step must stay flat (the 200 to 20 000).
FLAT_RANGE = (200, 20000)


SECTION_CASES = (
    ('gentle, limits', False, True),
    ('gentle, no limits', False, False),
    ('binding limits', True, True),
)


def sections_scaling(counts=SECTION_COUNTS, cases=SECTION_CASES, repeats=1, time_budget_s=None):
    """
    Median / p95 time per step for each snake length and case; and the growth exponents.

    cases: (label, binding, use_joint_limits); see core_bench.scaled_s_bend.
    """
    rows = []
    exponents = {}
    for label, binding, limits in cases:
        chosen = []
        for n in counts:
            scenario = scaled_s_bend(n, binding=binding)
            figures, _, _ = run_follower(scenario, use_joint_limits=limits, repeats=repeats,
                                         time_budget_s=time_budget_s)
            chosen.append(_row(figures, n_sections=n, case=label, path=scenario.name))
        rows.extend(chosen)
        exponents[label] = growth_exponent([r['n_sections'] for r in chosen],
                                           [r['median_ms'] for r in chosen])
    return rows, exponents


def points_scaling(counts=POINT_COUNTS, repeats=1, time_budget_s=None, flat_range=FLAT_RANGE):
    """Median / p95 time per step for each number of target points on the S-bend."""
    rows = []
    dense = paper_scenario('s_bend').dense
    for count in counts:
        interval = dense.length / (count - 1)
        scenario = paper_scenario('s_bend', interval=interval)
        figures, _, _ = run_follower(scenario, repeats=repeats, time_budget_s=time_budget_s)
        rows.append(_row(figures, interval_mm=1e3 * interval, requested_points=count))
    flat = [r['median_ms'] for r in rows
            if flat_range[0] <= r['requested_points'] <= flat_range[1]]
    spread = max(flat) / min(flat) if len(flat) >= 2 else None
    return rows, spread


def growth_exponent(sizes, medians):
    """Slope of log(time) against log(size): 1 is linear growth; None below two sizes."""
    pairs = [(s, t) for s, t in zip(sizes, medians) if t is not None and t > 0.0]
    if len(pairs) < 2:
        return None
    x = np.log([p[0] for p in pairs])
    y = np.log([p[1] for p in pairs])
    slope = np.polyfit(x, y, 1)[0]
    return float(slope) if math.isfinite(slope) else None


def _row(figures, **extra):
    """Pick the scaling table's columns from a run's figures."""
    row = {
        'joint_limits': figures['joint_limits'],
        'target_points': figures['target_points'],
        'steps': figures['steps'],
        'complete': figures['complete'],
        'median_ms': figures['time_per_step']['median_ms'],
        'p95_ms': figures['time_per_step']['p95_ms'],
        'iterations_total': figures['iterations_total'],
        'requested_points': figures['target_points'],
    }
    row.update(extra)
    return row
