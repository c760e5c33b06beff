"""Target paths: validation, equal-chord resampling, distances and splicing."""

import math

import numpy as np
import pytest

from snake_path_follower.core import PathError, scenarios, TargetPath


def test_rejects_non_finite_points():
    with pytest.raises(PathError, match='not finite'):
        TargetPath([[0, 0, 0], [1, np.nan, 0]])
    with pytest.raises(PathError, match='not finite'):
        TargetPath([[0, 0, 0], [np.inf, 0, 0]])


def test_rejects_wrong_shape_and_too_few_points():
    with pytest.raises(PathError, match='N x 3'):
        TargetPath([[0, 0], [1, 0]])
    with pytest.raises(PathError, match='N x 3'):
        TargetPath([0.0, 1.0, 2.0])
    with pytest.raises(PathError, match='two distinct'):
        TargetPath([[0, 0, 0]])
    with pytest.raises(PathError, match='two distinct'):
        TargetPath([[1, 2, 3], [1, 2, 3], [1, 2, 3]])
    with pytest.raises(PathError):
        TargetPath([['a', 0, 0], [1, 0, 0]])


def test_path_error_is_a_value_error():
    assert issubclass(PathError, ValueError)


def test_repeated_points_are_dropped():
    path = TargetPath([[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0], [1, 0, 0], [1, 1, 0]])
    assert len(path) == 3
    np.testing.assert_allclose(path.arc_lengths, [0.0, 1.0, 2.0])
    assert path.length == pytest.approx(2.0)


def test_points_are_read_only():
    path = TargetPath([[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError):
        path.points[0, 0] = 5.0


def test_resample_gives_equal_chords_on_the_path():
    ideal = scenarios.s_bend()
    target = ideal.resample(0.005)
    chords = np.linalg.norm(np.diff(target.points, axis=0), axis=1)
    np.testing.assert_allclose(chords[:-1], 0.005, atol=1e-12)
    assert 0.0 < chords[-1] <= 0.005 + 1e-12
    np.testing.assert_allclose(target.points[-1], ideal.points[-1], atol=1e-12)
    # Every resampled point lies on the original polyline.
    assert max(ideal.distance_to(p) for p in target.points[::17]) < 1e-12
    assert len(target) == math.ceil(ideal.length / 0.005) + 1


def test_resample_rejects_bad_interval():
    path = TargetPath([[0, 0, 0], [1, 0, 0]])
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(PathError):
            path.resample(bad)


def test_distance_nearest_and_point_at():
    path = TargetPath([[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    assert path.distance_to([0.5, 0.2, 0.0]) == pytest.approx(0.2)
    arc, distance = path.nearest([1.3, 0.5, 0.0])
    assert arc == pytest.approx(1.5)
    assert distance == pytest.approx(0.3)
    # The local search near a hint agrees with the global one.
    assert path.nearest([1.3, 0.5, 0.0], hint=1.4, window=0.3) == pytest.approx((arc, distance))
    np.testing.assert_allclose(path.point_at(1.25), [1.0, 0.25, 0.0])
    np.testing.assert_allclose(path.point_at(-1.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(path.point_at(9.0), [1.0, 1.0, 0.0])


def test_distances_near_matches_global_search():
    ideal = scenarios.s_bend(spacing=1e-3)
    rng = np.random.default_rng(3)
    arcs = rng.uniform(0.0, ideal.length, 50)
    points = np.array([ideal.point_at(s) for s in arcs]) + rng.normal(0.0, 0.01, (50, 3))
    distances, _ = ideal.distances_near(points, arcs + rng.normal(0.0, 0.005, 50))
    expected = [ideal.distance_to(p) for p in points]
    np.testing.assert_allclose(distances, expected, atol=1e-12)


def test_splice_keeps_the_traversed_part_and_continues_on_the_new_path():
    old = TargetPath([[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    new = TargetPath([[0.5, 0.001, 0], [1.5, 0.001, 0], [1.5, 1.0, 0]])
    joined = old.splice(new, 1.0, tolerance=0.01)
    np.testing.assert_allclose(joined.points[:2], [[0, 0, 0], [1, 0, 0]])
    np.testing.assert_allclose(joined.points[-1], [1.5, 1.0, 0.0])
    # Up to the join the arc lengths are those of the old path.
    assert joined.nearest([0.7, 0, 0])[0] == pytest.approx(0.7)
    assert joined.distance_to([1.5, 0.5, 0.0]) == pytest.approx(0.0, abs=1e-12)


def test_splice_rejects_a_path_too_far_from_the_join():
    old = TargetPath([[0, 0, 0], [1, 0, 0]])
    far = TargetPath([[0.5, 0.2, 0], [2.0, 0.2, 0]])
    with pytest.raises(PathError, match='farther than the tolerance'):
        old.splice(far, 0.5, tolerance=0.05)
