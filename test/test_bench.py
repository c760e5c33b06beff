"""Correctness of the benchmark suite (its speed is what it measures, not what it tests)."""

import json
import math

import numpy as np
import pytest
from scipy.optimize import check_grad

from snake_path_follower.core.kinematics import joint_rotation
from snake_path_follower.tools.bench.metrics import bending_angles, body_samples, PathDistance
from snake_path_follower.tools.bench.sqp_baseline import (chain_points, nearest_on_polyline,
                                                          PaperSqpFollower, SqpFollower)

RADIUS = 0.3


def arc_points(radius=RADIUS, angle=2.5, spacing=1e-3):
    """Sample an arc from the origin tangent to +x, turning left (centre (0, radius))."""
    phi = np.linspace(0.0, angle, int(radius * angle / spacing) + 1)
    return np.column_stack([radius * np.sin(phi), radius * (1.0 - np.cos(phi)),
                            np.zeros_like(phi)])


def test_chain_points_match_the_axis_convention():
    rng = np.random.default_rng(0)
    pitch, yaw = rng.uniform(-0.5, 0.5, (2, 4))
    lengths = np.array([0.1, 0.2, 0.15, 0.05])
    points, _, _ = chain_points(0.8, pitch, yaw, lengths)
    rotation = np.eye(3)
    expected = [np.array([0.3, 0.0, 0.0])]   # a_1 at the feed travel minus the body length
    for j in range(4):
        rotation = rotation @ joint_rotation(pitch[j], yaw[j])
        expected.append(expected[-1] + rotation[:, 0] * lengths[j])
    np.testing.assert_allclose(points, np.array(expected), atol=1e-15)


def test_sqp_analytic_gradient_is_exact():
    sqp = SqpFollower([0.185] * 6, math.radians(30.0), arc_points(spacing=5e-3))
    sqp.base_displacement = 0.7
    x = np.random.default_rng(1).normal(0.0, 0.2, 12)
    error = check_grad(lambda v: sqp._objective(v, False),
                       lambda v: sqp._objective(v, True)[1], x)
    scale = np.linalg.norm(sqp._objective(x, True)[1])
    assert error < 1e-5 * scale


@pytest.mark.parametrize('gradients', ['analytic', 'numeric'])
def test_sqp_straight_path_gives_straight_body(gradients):
    path = np.column_stack([np.linspace(0.0, 1.0, 201), np.zeros(201), np.zeros(201)])
    sqp = SqpFollower([0.2] * 4, math.radians(30.0), path, gradients=gradients)
    sqp.angles = np.random.default_rng(2).uniform(-0.05, 0.05, 8)
    result = sqp.step(0.9)
    np.testing.assert_allclose(result.pitch, 0.0, atol=1e-5)
    np.testing.assert_allclose(result.yaw, 0.0, atol=1e-5)
    np.testing.assert_allclose(result.points[:, 1:], 0.0, atol=1e-5)
    np.testing.assert_allclose(result.points[-1], [0.9, 0.0, 0.0], atol=1e-8)


@pytest.mark.parametrize('gradients', ['analytic', 'numeric'])
def test_sqp_puts_every_joint_on_a_circle_arc(gradients):
    # Fed in by the body length, a_1 is at the entry point: the exact answer has every joint
    # on the arc, link k a chord spanning 2 asin(L / 2R) of it, the first joint bent by half of
    # that against the feed axis.
    link = 0.1
    sqp = SqpFollower([link] * 4, math.radians(40.0), arc_points(), gradients=gradients)
    for base in np.linspace(0.0, 0.4, 21):   # feed in, warm-starting every step
        result = sqp.step(base)
    chord = 2.0 * math.asin(link / (2.0 * RADIUS))
    expected = np.array([[RADIUS * math.sin(k * chord), RADIUS * (1 - math.cos(k * chord)), 0]
                         for k in range(5)])
    np.testing.assert_allclose(result.points, expected, atol=2e-6)
    angles = bending_angles(result.points)
    np.testing.assert_allclose(angles, [chord / 2] + [chord] * 3, atol=5e-5)


def test_sqp_respects_the_joint_limit_on_a_too_tight_arc():
    # Each link of 0.185 m on R = 0.3 m needs 35.9 deg; a 30 deg limit cannot follow exactly.
    limit = math.radians(30.0)
    sqp = SqpFollower([0.185] * 4, limit, arc_points())
    distance = PathDistance(arc_points(), 1.0)
    for base in np.linspace(0.0, 0.34, 18):
        result = sqp.step(base)
        assert result.success
        assert np.max(bending_angles(result.points)) <= limit + 1e-12
    # Only the outer joints are on the arc yet: the limited body cuts the corner, while the
    # weighted tip stays on the path.
    assert np.max(bending_angles(result.points)) == pytest.approx(limit, abs=1e-9)
    assert np.max(distance.distances(result.points)) > 1e-3
    assert distance.distances(result.points[-1:])[0] < 1e-3


def test_paper_sqp_straight_path_gives_straight_body():
    # The paper's form: minimise max_i d_i + 10 d_tip (epigraph, finite differences). Its
    # optimum is a kink of every d_i, where SLSQP ends on a failed line search: the answer is
    # still the straight body, to the finite differences' resolution.
    path = np.column_stack([np.linspace(0.0, 1.0, 201), np.zeros(201), np.zeros(201)])
    sqp = PaperSqpFollower([0.2] * 4, math.radians(30.0), path)
    sqp.angles = np.random.default_rng(2).uniform(-0.05, 0.05, 8)
    result = sqp.step(0.9)
    np.testing.assert_allclose(result.pitch, 0.0, atol=1e-4)
    np.testing.assert_allclose(result.yaw, 0.0, atol=1e-4)
    np.testing.assert_allclose(result.points[:, 1:], 0.0, atol=2e-5)
    np.testing.assert_allclose(result.points[-1], [0.9, 0.0, 0.0], atol=1e-7)
    assert 0.0 <= sqp.bound < 2e-5    # t: the largest joint distance


def test_paper_sqp_puts_every_joint_on_a_circle_arc():
    # As the summed-squares test above, fed in in 5 warm-started steps on a 5 mm polyline of
    # the arc (its chords sag by 10 um): every joint on the arc, the epigraph bound t (nearly)
    # active.
    link = 0.1
    path = arc_points(spacing=5e-3)
    sqp = PaperSqpFollower([link] * 4, math.radians(40.0), path)
    for base in np.linspace(0.0, 0.4, 5):
        result = sqp.step(base)
        assert np.max(bending_angles(result.points)) <= math.radians(40.0) + 1e-12
    chord = 2.0 * math.asin(link / (2.0 * RADIUS))
    expected = np.array([[RADIUS * math.sin(k * chord), RADIUS * (1 - math.cos(k * chord)), 0]
                         for k in range(5)])
    np.testing.assert_allclose(result.points, expected, atol=2e-5)
    # Joints within 20 um of the arc leave each bend within 2 * 20 um / 0.1 m = 4e-4 rad of the
    # chord angle (SLSQP's last iterate depends on the BLAS's summation order, e.g. its threads)
    np.testing.assert_allclose(bending_angles(result.points), [chord / 2] + [chord] * 3,
                               atol=2 * 2e-5 / link + 1e-5)
    distances = np.sqrt(nearest_on_polyline(result.points[1:], path)[1])
    # t bounds every distance up to SLSQP's feasibility at ftol 1e-9 with numeric gradients
    # (seen: violated by 1.1e-8 m on one machine's BLAS), 1 % of the 10 um sag.
    assert np.max(distances) - 1e-7 <= sqp.bound <= np.max(distances) + 1e-6
    assert distances[-1] < 1e-5


def test_path_distance_is_exact_for_points_off_an_arc():
    distance = PathDistance(arc_points(spacing=1e-4), 1.0)
    centre = np.array([0.0, RADIUS, 0.0])
    phi = np.linspace(0.1, 2.0, 7)
    offsets = np.linspace(-0.02, 0.03, 7)
    directions = np.column_stack([np.sin(phi), -np.cos(phi), np.zeros_like(phi)])
    query = centre + (RADIUS + offsets)[:, None] * directions
    query[3, 2] = 0.01   # one point out of the plane
    expected = np.hypot(offsets, query[:, 2])
    np.testing.assert_allclose(distance.distances(query), expected, atol=1e-8)
    # Behind the entry point the feed axis counts as path.
    assert distance.distances([[-0.5, 0.002, 0.0]])[0] == pytest.approx(0.002, abs=1e-12)


def test_body_samples_cover_every_link():
    points = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 1.0, 0]])
    samples = body_samples(points, per_link=4)
    assert len(samples) == 9
    np.testing.assert_allclose(samples[2], [0.5, 0, 0])
    np.testing.assert_allclose(samples[-1], points[-1])


def test_suite_json_has_every_field(tmp_path, capsys):
    from snake_path_follower.tools.bench import main

    output = tmp_path / 'bench.json'
    assert main(['--json', '--output', str(output), '--scenarios', 's_bend',
                 '--interpolations', 'triangle', '--repeats', '1', '--max-steps', '30',
                 '--sections', '6', '12', '--points', '200', '2000', '--scaling-budget', '0.3',
                 '--sqp', 'analytic', 'paper', '--sqp-steps', '8', '--sqp-paper-steps', '2',
                 '--skip-ros', '--skip-safety']) == 0
    printed = json.loads(capsys.readouterr().out)
    results = json.loads(output.read_text())
    assert printed == results
    assert set(results) == {'meta', 'core', 'sqp', 'comparisons', 'scaling', 'ros_loop',
                            'safety', 'targets'}
    core = results['core']
    assert len(core) == 2   # s_bend x (limits, no limits) x triangle
    for row in core:
        assert row['steps'] == 30
        for key in ('median_ms', 'p95_ms', 'mean_ms', 'max_ms', 'samples'):
            assert row['time_per_step'][key] is not None
        for key in ('tip_deviation_max_mm', 'body_deviation_max_mm', 'max_angle_deg',
                    'iterations_total', 'iterations_max', 'all_converged', 'stop_reason'):
            assert key in row
        # Our deviation measurement agrees with the follower's own.
        assert row['tip_deviation_max_mm'] == pytest.approx(
            row['follower_tip_deviation_max_mm'], abs=1e-6)
    limited = next(r for r in core if r['joint_limits'])
    assert limited['max_angle_deg'] <= 30.0 + 1e-6
    sqp, paper = results['sqp']
    assert sqp['steps'] == 8 and sqp['max_angle_deg'] <= 30.0 + 1e-6
    assert sqp['variant'] == 'analytic' and sqp['feed_steps'] == 30
    assert paper['variant'] == 'paper' and paper['role'] == 'issue'
    assert paper['steps'] == 2 and paper['feed_steps'] == 30 and not paper['complete']
    assert paper['max_angle_deg'] <= 30.0 + 1e-6
    for comparison in results['comparisons']:
        assert comparison['speedup'] > 0 and comparison['tip_accuracy_ratio'] is not None
    assert [c['issue_baseline'] for c in results['comparisons']] == [False, True]
    assert results['comparisons'][1]['steps_compared'] == 2
    scaling = results['scaling']
    assert [r['n_sections'] for r in scaling['sections']] == [6, 12] * 3
    assert [r['requested_points'] for r in scaling['points']] == [200, 2000]
    assert set(scaling['sections_exponent']) == {'gentle, limits', 'gentle, no limits',
                                                 'binding limits'}
    assert scaling['points_spread'] >= 1.0
    ros = results['ros_loop']
    assert ros['skipped'] == '--skip-ros'
    for key in ('path_latency', 'planner_compute', 'joint_states', 'cpu', 'can', 'peak_rss_mb'):
        assert key in ros
    names = [t['name'] for t in results['targets']]
    # Two SQP variants: a speed-up and an accuracy row each (11 before the safety rows);
    # four safety rows (n/a here).
    assert len(names) == 15
    # The targets (vs the paper's formulation) come first and say so.
    assert "the issue's target" in results['targets'][1]['target']
    assert 'paper' in results['targets'][1]['name']
    assert 'reference' in results['targets'][3]['target']
    assert all(t['passed'] in (True, False, None) for t in results['targets'])


def test_safety_rows_time_every_hard_path_and_a_large_path():
    from snake_path_follower.tools.bench import core_bench, large_path, report

    rows = core_bench.step_time_suite(repeats=1)
    assert {r['path'] for r in rows} >= {'s_bend', 'u_turn r=10 mm', 'conic helix from t=0'}
    for row in rows:
        assert row['steps'] > 0 and 0.0 < row['worst_step_ms'] <= row['max_ms']
    planner = {r['path']: r['stop'] for r in rows if r['kind'] == 'planner'}
    assert planner['s_bend'] == 'end of path'
    assert all(stop.startswith('blocked') for path, stop in planner.items() if path != 's_bend')
    large = large_path.measure(poses=5000, trials=1)
    assert large['poses'] == 5000 and large['accept_max_s'] > 0.0
    assert large['steps_during'] >= 1 and large['oversized_refused_ms'] is not None
    text = report.render({'safety': {'step_times': rows, 'large_path': large}})
    assert 'too tight to follow' in text and 'Large path during a motion' in text
