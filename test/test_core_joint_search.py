"""The joint search against a plain scan of the path: same point, any path, any fair hint."""

import math

from hypothesis import assume, event, given, settings, strategies as st
import numpy as np
import pytest
from snake_path_follower.core.joint_search import (
    ARC_RATIO, JointSearch, NoPointAtLength, proportional_point, triangle_point)


def scan(vertices, a, own_k, length):
    """
    Find the next joint by the definition, by brute force.

    Walk a, vertex own_k + 1, own_k + 2, ... to the first vertex at `length` or more from
    `a`; the crossing is on the segment before it.

    Return (point, k) as JointSearch does, or None when the path ends, or when that vertex
    lies more than ARC_RATIO * length of arc beyond vertex own_k + 1 (a path that coils
    inside the sphere is too tight for a link: the search gives up there).
    """
    a = np.asarray(a, dtype=float)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(vertices, axis=0), axis=1))])
    give_up = arc[own_k + 1] + ARC_RATIO * length
    p, k = a, own_k
    for q_index in range(own_k + 1, len(vertices)):
        q = vertices[q_index]
        if np.linalg.norm(q - a) >= length:
            if arc[q_index] > give_up:
                return None
            # The one crossing of segment p-q (p inside the sphere, q outside).
            d = q - p
            b = np.dot(p - a, d)
            c = np.dot(p - a, p - a) - length * length
            t = (-b + math.sqrt(b * b - np.dot(d, d) * c)) / np.dot(d, d)
            return p + t * d, k
        p, k = q, q_index
    return None


@st.composite
def paths(draw):
    """Polylines of 20-200 vertices, segments 1-20 mm, turning up to 60 deg per vertex."""
    count = draw(st.integers(20, 200))
    seed = draw(st.integers(0, 2**32 - 1))
    turn = math.radians(draw(st.floats(0.0, 60.0)))
    random = np.random.default_rng(seed)
    direction = np.array([1.0, 0.0, 0.0])
    points = [np.zeros(3)]
    for _ in range(count - 1):
        axis = np.cross(direction, random.normal(size=3))
        axis /= np.linalg.norm(axis)
        angle = random.uniform(0.0, turn)
        direction = (direction * math.cos(angle) + np.cross(axis, direction) * math.sin(angle))
        points.append(points[-1] + random.uniform(0.001, 0.02) * direction)
    return np.array(points)


@settings(max_examples=300, deadline=None)
@given(paths(), st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.01, 0.2),
       st.integers(-5, 250))
def test_the_search_finds_the_scan_s_point_whatever_the_hint(
        vertices, where, along, length, hint):
    own_k = int(where * (len(vertices) - 2))
    a = vertices[own_k] + along * (vertices[own_k + 1] - vertices[own_k])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(vertices, axis=0), axis=1))])
    search = JointSearch([tuple(v) for v in vertices], list(arc), False, 64)
    expected = scan(vertices, a, own_k, length)
    # The hint is trusted not to lie beyond a vertex where the path, having left the sphere,
    # comes back into it (the walk would start inside the second stretch). The follower's
    # hints are where each joint was, moved by the feed: before or at the crossing.
    crossing = expected[1] + 1 if expected is not None else len(vertices)
    comes_back = any(np.linalg.norm(vertices[j] - a) < length
                     for j in range(crossing, min(hint, len(vertices) - 1) + 1))
    event('hint beyond a return into the sphere' if comes_back else 'any other hint')
    assume(not comes_back)
    try:
        point, k = search.find_next_joint(tuple(a), length, own_k, hint)
    except NoPointAtLength:
        assert expected is None
        return
    assert expected is not None, 'found a point where the scan finds none'
    np.testing.assert_allclose(point, expected[0], atol=1e-9)
    assert k == expected[1]
    assert math.dist(point, a) == pytest.approx(length, abs=1e-9)


def test_triangle_and_proportional_points_are_a_link_s_length_away_on_the_segment():
    a, p, q, length = (0.0, 0.0, 0.0), (0.05, 0.01, 0.0), (0.12, 0.03, 0.01), 0.1
    pd2 = sum(c * c for c in p)
    qd2 = sum(c * c for c in q)
    point = triangle_point(*a, *p, *q, qd2, length * length)
    assert math.dist(point, a) == pytest.approx(length, abs=1e-12)
    # On the segment: collinear with p and q, between them.
    segment = np.subtract(q, p)
    t = np.dot(np.subtract(point, p), segment) / np.dot(segment, segment)
    assert 0.0 <= t <= 1.0
    np.testing.assert_allclose(point, np.add(p, t * segment), atol=1e-12)
    # The proportional approximation keeps the link exactly L long, near the triangle's point.
    approx = proportional_point(*a, *p, pd2, *q, qd2, length)
    assert math.dist(approx, a) == pytest.approx(length, abs=1e-12)
    assert math.dist(approx, point) < 0.1 * length
