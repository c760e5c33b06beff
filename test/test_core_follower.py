"""The path follower against the paper's S-bend, and its guarantees on any path."""

import copy
import math
import pickle
import sys
import threading

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest

from snake_path_follower.core import (Arrangement, bending_angles, forward_kinematics,
                                      hard_paths, inverse_kinematics, PathError, PathFollower,
                                      scenarios, SnakeModel, TargetPath)

LIMIT = math.radians(30.0)
STEP = 0.005


def paper_model(**kwargs):
    return SnakeModel([0.185] * 6, LIMIT, **kwargs)


@pytest.fixture(scope='module')
def s_bend():
    ideal = scenarios.s_bend()
    return ideal, ideal.resample(STEP)


def follow(model, target, **kwargs):
    follower = PathFollower(model, target, **kwargs)
    arrangements = []
    while not follower.done:
        arrangements.append(follower.step(STEP))
        assert len(arrangements) < 2000
    return follower, arrangements


def figures(arrangements):
    return {
        'tip_mm': 1e3 * max(a.tip_deviation for a in arrangements),
        'envelope_mm': 1e3 * max(a.body_deviation for a in arrangements),
        'max_deg': math.degrees(max(a.bending.max() for a in arrangements)),
        'iterations': sum(a.iterations - 1 for a in arrangements),
    }


@pytest.fixture(scope='module')
def s_bend_runs(s_bend):
    ideal, target = s_bend
    runs = {}
    for interpolation in ('triangle', 'proportional'):
        for limits in (False, True):
            follower, arrangements = follow(paper_model(), target, interpolation=interpolation,
                                            use_joint_limits=limits, reference=ideal)
            runs[interpolation, limits] = (follower, arrangements, figures(arrangements))
    return runs


def test_s_bend_without_limits_matches_the_paper(s_bend_runs):
    for interpolation in ('triangle', 'proportional'):
        _, arrangements, fig = s_bend_runs[interpolation, False]
        # Every link a chord of R = 300 mm: 2 asin(L / 2R) = 35.92 deg.
        assert fig['max_deg'] == pytest.approx(35.92, abs=0.01)
        assert fig['tip_mm'] <= 0.03
        assert 14.0 <= fig['envelope_mm'] <= 16.0
        assert all(a.iterations == 1 and a.converged for a in arrangements)


def test_s_bend_with_limits_matches_the_paper(s_bend_runs):
    _, arrangements, fig = s_bend_runs['triangle', True]
    assert fig['max_deg'] <= 30.0
    assert fig['max_deg'] > 29.98
    assert fig['tip_mm'] <= 0.03
    assert 29.0 <= fig['envelope_mm'] <= 34.0
    assert abs(fig['iterations'] - 305) <= 0.25 * 305
    assert all(a.converged for a in arrangements)


def test_s_bend_proportional_with_limits_is_of_the_same_order(s_bend_runs):
    _, arrangements, fig = s_bend_runs['proportional', True]
    triangle = s_bend_runs['triangle', True][2]
    assert fig['max_deg'] <= 30.0
    assert fig['tip_mm'] <= 0.03
    assert 29.0 <= fig['envelope_mm'] <= 34.0
    # The paper: 357 against 305 for the triangle solution.
    assert triangle['iterations'] <= fig['iterations'] <= 1.5 * triangle['iterations']


def test_tip_lands_exactly_on_the_end(s_bend, s_bend_runs):
    _, target = s_bend
    for follower, arrangements, _ in s_bend_runs.values():
        assert follower.done
        assert follower.stop_reason == 'end of path'
        last = arrangements[-1]
        assert last.tip_arc_length == pytest.approx(target.length, abs=1e-9)
        np.testing.assert_allclose(last.points[-1], target.points[-1], atol=1e-8)
        # The tip never went past the end before.
        assert all(a.tip_arc_length <= target.length + 1e-9 for a in arrangements)
        # A further step forward stays where it is.
        again = follower.step(STEP)
        assert follower.done and again.base_displacement == last.base_displacement


def test_table_4_iterations_grow_as_the_tolerance_shrinks(s_bend):
    ideal, target = s_bend
    totals = []
    for tolerance_deg in (1.0, 0.1, 0.01):
        _, arrangements = follow(paper_model(), target, tolerance=math.radians(tolerance_deg))
        totals.append(sum(a.iterations - 1 for a in arrangements))
        assert max(a.bending.max() for a in arrangements) <= LIMIT
    assert totals[0] < totals[1] < totals[2]


def test_arrangements_are_consistent_chains(s_bend_runs):
    lengths = paper_model().link_lengths
    for _, arrangements, _ in s_bend_runs.values():
        for a in arrangements[::7]:
            np.testing.assert_allclose(np.linalg.norm(np.diff(a.points, axis=0), axis=1),
                                       lengths, atol=1e-9)
            np.testing.assert_allclose(a.points[0], [a.base_displacement - 1.11, 0, 0],
                                       atol=1e-12)
            np.testing.assert_allclose(forward_kinematics(a.base_displacement, a.pitch, a.yaw,
                                                          lengths), a.points, atol=1e-9)
            d, pitch, yaw = inverse_kinematics(a.points)
            assert d == pytest.approx(a.base_displacement, abs=1e-9)
            np.testing.assert_allclose(bending_angles(a.points), a.bending, atol=1e-9)


def test_start_is_the_straight_body_with_the_tip_at_the_origin(s_bend):
    follower = PathFollower(paper_model(), s_bend[1])
    start = follower.arrangement
    np.testing.assert_allclose(start.points, paper_model().straight_points(0.0), atol=1e-12)
    assert start.base_displacement == 0.0
    assert not follower.done and follower.stop_reason == ''


def test_retracting_retraces_and_returns_to_the_straight_start(s_bend):
    follower = PathFollower(paper_model(), s_bend[1])
    forward = {}
    while not follower.done:
        a = follower.step(STEP)
        forward[round(a.base_displacement, 9)] = a
    checked = 0
    # The last increment was shortened to land on the end: undo it first, then whole steps.
    displacements = sorted(forward)
    increments = [displacements[-2] - displacements[-1]] + [-STEP] * 1000
    for increment in increments:
        a = follower.step(increment)
        key = round(a.base_displacement, 9)
        if key in forward:
            np.testing.assert_allclose(a.points, forward[key].points, atol=1e-6)
            checked += 1
        assert a.bending.max() <= LIMIT
        if follower.done:
            break
    assert checked > 100
    assert follower.stop_reason == 'entry point'
    np.testing.assert_allclose(follower.arrangement.points, paper_model().straight_points(0.0),
                               atol=1e-9)
    follower.step(STEP)
    assert not follower.done and follower.stop_reason == ''


def test_feed_stroke_stops_the_base(s_bend):
    follower, arrangements = follow(paper_model(feed_stroke=0.3), s_bend[1])
    assert follower.stop_reason == 'feed stroke'
    assert arrangements[-1].base_displacement == pytest.approx(0.3)
    assert arrangements[-1].tip_arc_length < s_bend[1].length


def tight_circle(radius=0.12, turns=1.2, spacing=0.005):
    angle = np.linspace(0.0, 2 * math.pi * turns, int(2 * math.pi * turns * radius / 1e-4))
    dense = TargetPath(np.column_stack([radius * np.sin(angle), radius * (1 - np.cos(angle)),
                                        np.zeros_like(angle)]))
    return dense.resample(spacing)


def test_path_too_tight_stays_within_limits_and_reports_the_shortfall():
    target = tight_circle()
    follower, arrangements = follow(paper_model(), target, max_iterations=50)
    assert all(a.bending.max() <= LIMIT for a in arrangements)
    assert all(1 <= a.iterations <= 50 for a in arrangements)
    assert not all(a.converged for a in arrangements)
    assert max(a.body_deviation for a in arrangements) > 0.02
    for a in arrangements[::5]:
        np.testing.assert_allclose(np.linalg.norm(np.diff(a.points, axis=0), axis=1),
                                   paper_model().link_lengths, atol=1e-9)
    assert follower.stop_reason in ('end of path', 'feed stroke')


def test_work_per_step_does_not_grow_with_the_number_of_target_points():
    ideal = scenarios.s_bend(spacing=2e-5)
    visits = []
    for interval in (0.005, ideal.length / 20000):
        follower = PathFollower(paper_model(), ideal.resample(interval))
        steps = 0
        while not follower.done and steps < 120:
            follower.step(STEP)
            steps += 1
        visits.append(follower.visits / steps)
    # 100 times the points: a logarithmic search costs a few more visits, not 100 times.
    assert visits[1] < 3.0 * visits[0]


def test_deviations_are_measured_lazily_and_survive_copies(s_bend):
    ideal, target = s_bend
    follower = PathFollower(paper_model(), target, reference=ideal)
    for _ in range(100):
        a = follower.step(STEP)
    # The step's computation alone, without moving: the same arrangement.
    np.testing.assert_allclose(follower.arrangement_at(a.base_displacement).points, a.points,
                               atol=1e-12)
    assert follower.arrangement.base_displacement == a.base_displacement
    plain = pickle.loads(pickle.dumps(a))
    assert type(plain) is Arrangement
    assert plain.body_deviation == a.body_deviation > 0.01
    assert copy.copy(a).tip_deviation == a.tip_deviation < 3e-5


def test_replace_path_with_a_splice_continues_on_the_new_path(s_bend):
    _, target = s_bend
    follower = PathFollower(paper_model(), target)
    for _ in range(60):
        follower.step(STEP)
    tip_arc = follower.arrangement.tip_arc_length
    straight = TargetPath([target.point_at(tip_arc), target.point_at(tip_arc) + [0.5, 0, 0]])
    joined = target.splice(straight, tip_arc, tolerance=1e-3)
    follower.replace_path(joined)
    while not follower.done:
        follower.step(STEP)
    assert follower.stop_reason in ('end of path', 'feed stroke')
    assert follower.arrangement.bending.max() <= LIMIT


def test_a_copy_follows_a_new_path_without_disturbing_the_original(s_bend):
    # The planner prepares a joined path on a copy while the original keeps stepping.
    _, target = s_bend
    original = PathFollower(paper_model(), target)
    for _ in range(60):
        original.step(STEP)
    untouched = PathFollower(paper_model(), target)
    for _ in range(60):
        untouched.step(STEP)
    fork = original.copy()
    tip_arc = fork.arrangement.tip_arc_length
    straight = TargetPath([target.point_at(tip_arc), target.point_at(tip_arc) + [0.5, 0, 0]])
    fork.replace_path(target.splice(straight, tip_arc, tolerance=1e-3))
    for _ in range(30):
        fork.step(STEP)
        original.step(STEP)
        untouched.step(STEP)
    np.testing.assert_array_equal(original.arrangement.points, untouched.arrangement.points)
    assert not np.allclose(fork.arrangement.points, original.arrangement.points)


def test_rejects_bad_arguments(s_bend):
    target = s_bend[1]
    with pytest.raises(ValueError):
        PathFollower(paper_model(), target, interpolation='spline')
    with pytest.raises(ValueError):
        PathFollower(paper_model(), target, tolerance=LIMIT)
    with pytest.raises(PathError, match='origin'):
        PathFollower(paper_model(), TargetPath([[1, 0, 0], [2, 0, 0]]))
    with pytest.raises(ValueError):
        SnakeModel([0.1, -0.1], 0.5)
    with pytest.raises(ValueError):
        SnakeModel([0.1, 0.1], [0.5, 0.5, 0.5])
    with pytest.raises(ValueError):
        PathFollower(paper_model(), target).step(math.nan)


# ---------------------------------------------------------------- property tests

@st.composite
def manipulators(draw):
    n = draw(st.integers(1, 12))
    lengths = draw(st.lists(st.floats(0.05, 0.25), min_size=n, max_size=n))
    if draw(st.booleans()):
        limits = draw(st.floats(math.radians(10), math.radians(60)))
    else:
        limits = draw(st.lists(st.floats(math.radians(10), math.radians(60)), min_size=n,
                               max_size=n))
    return SnakeModel(lengths, limits)


@st.composite
def smooth_paths(draw):
    """Draw a smooth 3D curve from the origin, heading roughly +x, sampled finely."""
    amplitudes = draw(st.lists(st.floats(-0.15, 0.15), min_size=4, max_size=4))
    waves = draw(st.lists(st.floats(0.5, 8.0), min_size=4, max_size=4))
    length = draw(st.floats(0.3, 1.5))
    x = np.linspace(0.0, length, 1500)
    y = sum(a * (np.sin(w * x) - w * x * np.exp(-x)) for a, w in zip(amplitudes[:2], waves[:2]))
    z = sum(a * (1.0 - np.cos(w * x)) for a, w in zip(amplitudes[2:], waves[2:]))
    return TargetPath(np.column_stack([x, y, z]))


@settings(max_examples=40, deadline=None)
@given(model=manipulators(), curve=smooth_paths(),
       interpolation=st.sampled_from(['triangle', 'proportional']))
def test_any_path_any_manipulator_stays_within_limits(model, curve, interpolation):
    spacing = min(model.link_lengths) / 12.0
    target = curve.resample(spacing)
    # Behind the entry point the working path is the feed axis.
    working = TargetPath(np.vstack([[[-10.0, 0.0, 0.0]], target.points]))
    limited = PathFollower(model, target, interpolation=interpolation, max_iterations=40)
    plain = PathFollower(model, target, interpolation=interpolation, use_joint_limits=False)
    limits = model.joint_limits
    for _ in range(60):
        a = limited.step(spacing * 1.5)
        b = plain.step(spacing * 1.5)
        assert np.all(a.bending <= limits)
        assert 1 <= a.iterations <= 40
        np.testing.assert_allclose(np.linalg.norm(np.diff(a.points, axis=0), axis=1),
                                   model.link_lengths, atol=1e-9)
        assert abs(a.points[0, 1]) == 0.0 and abs(a.points[0, 2]) == 0.0
        # Converged means on the path: never claimed for a body off it.
        assert a.converged == (a.limits_met and a.tip_deviation <= limited.tip_tolerance
                               and a.body_deviation <= limited.body_tolerance)
        if interpolation == 'triangle':
            # The plain method puts every joint point on the target polyline.
            assert max(working.distance_to(p) for p in b.points) < 1e-9
        if np.all(b.bending < limits - 1e-6) and a.base_displacement == b.base_displacement:
            # No limit active: the limited arrangement is the plain one, on the path.
            np.testing.assert_allclose(a.points, b.points, atol=1e-9)
            assert a.iterations == 1 and a.converged
        if limited.done or plain.done:
            break


@pytest.mark.parametrize('interpolation', ['triangle', 'proportional'])
def test_vertices_examined_per_step_stay_flat_from_200_to_20000_points(interpolation):
    # The searches predict each crossing from arc length: 100 times the points costs a few
    # more vertices per step at most (measured 1.3x), where walking from the previous
    # position costs about twice as many.
    ideal = scenarios.s_bend()
    visits = []
    for count in (200, 20000):
        target = ideal.resample(ideal.length / (count - 1))
        follower = PathFollower(paper_model(), target, interpolation=interpolation)
        steps = 0
        while not follower.done:
            follower.step(STEP)
            steps += 1
        visits.append(follower.visits / steps)
    assert visits[1] < 1.5 * visits[0]


# ---------------------------------------------------------------- honest flags

def test_converged_is_never_claimed_off_the_path():
    # Entered at t = 0 the conic helix needs 53 deg: the later passes run on the joint points
    # themselves and meet the limits with the body far from the path.
    follower = PathFollower(paper_model(), hard_paths.conic_helix_t0().resample(STEP))
    arrangements = [follower.step(STEP) for _ in range(80)]
    off = [a for a in arrangements if a.body_deviation > follower.body_tolerance]
    assert off, 'the helix from t = 0 must take the body off the path'
    assert not any(a.converged for a in off)
    assert any(a.limits_met for a in off)  # what `converged` used to say
    assert all(a.converged for a in arrangements[:5])


@pytest.mark.parametrize('make', [hard_paths.reversing, hard_paths.heading_back,
                                  hard_paths.u_turn])
def test_end_of_path_only_with_the_tip_on_the_end(make):
    target = make().resample(STEP)
    follower = PathFollower(paper_model(), target)
    for _ in range(400):
        a = follower.step(STEP)
        if follower.done:
            break
    assert follower.done
    end_distance = np.linalg.norm(a.points[-1] - target.points[-1])
    if follower.stop_reason == 'end of path':
        assert end_distance <= follower.tip_tolerance
    else:
        assert end_distance > follower.tip_tolerance
        assert follower.stop_reason in ('off the path', 'feed stroke')
    assert follower.stop_reason != 'end of path'


def test_tolerances_decide_what_counts_as_on_the_path(s_bend):
    # The S-bend with limits puts the body 33.5 mm off the path: converged within 50 mm,
    # not within 10 mm, with the same geometry.
    _, target = s_bend
    loose = PathFollower(paper_model(), target)
    tight = PathFollower(paper_model(), target, body_tolerance=0.01)
    flags = []
    while not loose.done:
        a, b = loose.step(STEP), tight.step(STEP)
        np.testing.assert_array_equal(a.points, b.points)
        flags.append((a.converged, b.converged, a.body_deviation))
    assert all(f[0] for f in flags)
    assert not all(f[1] for f in flags)
    assert all(f[1] == (f[2] <= 0.01) for f in flags)
    with pytest.raises(ValueError, match='body_tolerance'):
        PathFollower(paper_model(), target, body_tolerance=0.0)


def test_stepped_evaluates_a_step_without_moving(s_bend):
    _, target = s_bend
    follower = PathFollower(paper_model(), target)
    for _ in range(50):
        follower.step(STEP)
    before = follower.arrangement
    trial, fork = follower.stepped(STEP)
    assert follower.arrangement is before
    np.testing.assert_array_equal(fork.arrangement.points, trial.points)
    np.testing.assert_allclose(follower.step(STEP).points, trial.points, atol=1e-12)
    tip, body = follower.deviation(trial.points)
    assert tip == pytest.approx(trial.tip_deviation, abs=1e-9)
    assert body == pytest.approx(trial.body_deviation, abs=1e-9)


def test_copies_step_in_different_threads_as_they_would_one_after_the_other():
    # The planner steps its follower while its path thread previews a copy. A search state
    # shared by the copies made them corrupt each other's joint points (seen as a false
    # 'blocked' on the S-bend under load); switching threads every microsecond makes that
    # interleaving all but certain.
    model = SnakeModel(np.array([0.185] * 6), math.radians(30.0))
    path = scenarios.s_bend().resample(0.005)

    def run(follower, out):
        while not follower.done:
            out.append(np.array(follower.step(0.005).points))

    alone = []
    run(PathFollower(model, path), alone)
    follower = PathFollower(model, path)
    runs = [[], [], []]
    threads = [threading.Thread(target=run, args=(follower.copy() if i else follower, out))
               for i, out in enumerate(runs)]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60.0)
    finally:
        sys.setswitchinterval(interval)
    for out in runs:
        assert len(out) == len(alone)
        np.testing.assert_allclose(np.array(out), np.array(alone), atol=1e-12)
