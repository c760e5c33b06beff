"""Cable kinematics: exact lengths, their inverse, and the drive scalings."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from snake_path_follower.hardware.cable_model import (
    CableModel, DriveLimits, FeedScaling, ServoScaling)

RADIUS = 0.008
OFFSET = 0.006
N = 6
BENDING_RANGE = math.radians(40.0)


def model(n=N, **kwargs):
    """Six 185 mm sections, 8 mm hole circle, disks 6 mm from the joint centres."""
    args = {'hole_radius': RADIUS, 'disk_offset': OFFSET,
            'section_phase': np.radians(40.0) * np.arange(n)}
    args.update(kwargs)
    return CableModel(n, **args)


def random_angles(rng, n, max_bending=BENDING_RANGE):
    """Joint angles with a bending angle arccos(cos p cos y) up to max_bending, any direction."""
    bending = rng.uniform(0.0, max_bending, n)
    direction = rng.uniform(-math.pi, math.pi, n)
    # Bending axis direction -> (pitch, yaw) of Rz(yaw) Ry(pitch) with that link direction.
    link = np.stack([np.cos(bending), np.sin(bending) * np.cos(direction),
                     np.sin(bending) * np.sin(direction)], axis=-1)
    yaw = np.arctan2(link[:, 1], link[:, 0])
    pitch = np.arctan2(-link[:, 2], np.hypot(link[:, 0], link[:, 1]))
    return pitch, yaw


def test_straight_body_has_no_length_change():
    cables = model()
    zeros = np.zeros(N)
    np.testing.assert_allclose(cables.cable_lengths(zeros, zeros), cables.straight_lengths(),
                               atol=1e-15)
    np.testing.assert_allclose(cables.length_changes(zeros, zeros), 0.0, atol=1e-15)


def test_straight_length_is_distance_of_the_sections_end_disk():
    cables = model()
    expected = 0.185 * np.arange(1, N + 1)
    np.testing.assert_allclose(cables.straight_lengths(), np.repeat(expected[:, None], 3, 1),
                               atol=1e-15)


def test_reference_crossing_length_matches_vectorised_lengths():
    cables = model()
    rng = np.random.default_rng(3)
    pitch, yaw = random_angles(rng, N)
    lengths = cables.cable_lengths(pitch, yaw)
    for i in range(N):
        for k in range(3):
            by_matrix = sum(cables.crossing_length(j, i, k, pitch[j], yaw[j])
                            for j in range(i + 1))
            interior = 0.185 * (i + 1) - 2.0 * OFFSET * (i + 1)
            assert lengths[i, k] == pytest.approx(by_matrix + interior, abs=1e-15)


@pytest.mark.parametrize('theta', [math.radians(5.0), math.radians(30.0),
                                   math.radians(40.0)])
def test_pure_yaw_bend_shortens_inside_cable_by_hand_derived_amount(theta):
    # Cable 0 of section 1 lies on +y; positive yaw turns link 1 towards +y, so that cable is on
    # the inside of the bend and in the bending plane (the xy plane). Bending by theta takes
    # the hole after the joint to (h cos theta - r sin theta, h sin theta + r cos theta); its
    # distance from (-h, r) is 2 (h cos(theta / 2) - r sin(theta / 2)).
    cables = model(n=1, section_phase=0.0)
    lengths = cables.cable_lengths(np.zeros(1), np.array([theta]))
    inside = 2.0 * (OFFSET * math.cos(theta / 2) - RADIUS * math.sin(theta / 2))
    straight = 2.0 * OFFSET
    assert lengths[0, 0] - cables.straight_lengths()[0, 0] == pytest.approx(
        inside - straight, abs=1e-15)
    # Cables 1 and 2 (at +-120 deg) are on the outside and get longer, symmetrically.
    assert lengths[0, 1] > cables.straight_lengths()[0, 1]
    assert lengths[0, 1] == pytest.approx(lengths[0, 2], abs=1e-15)


@pytest.mark.parametrize('theta', [math.radians(10.0), math.radians(-25.0)])
def test_pure_pitch_bend_in_cable_plane(theta):
    # Cable 0 at psi = -90 deg lies on -z: positive pitch turns the link towards -z, so it is
    # inside for theta > 0 and outside (2 (h cos + r sin)) for theta < 0.
    cables = model(n=1, section_phase=-math.pi / 2)
    length = cables.cable_lengths(np.array([theta]), np.zeros(1))[0, 0]
    interior = 0.185 - 2.0 * OFFSET
    expected = 2.0 * (OFFSET * math.cos(theta / 2) - RADIUS * math.sin(theta / 2))
    assert length - interior == pytest.approx(expected, abs=1e-15)


def test_small_bend_length_change_is_radius_times_angle():
    cables = model(n=1, section_phase=0.3)
    angle = 1e-6
    change = cables.length_changes(np.array([angle]), np.zeros(1))[0]
    psi = 0.3 + np.arange(3) * 2 * np.pi / 3
    # First order only: the second-order term and rounding are ~1e-15 m here.
    np.testing.assert_allclose(change, RADIUS * angle * np.sin(psi), rtol=1e-5, atol=1e-17)


def test_bending_joint_one_changes_every_sections_cables():
    cables = model()
    pitch = np.zeros(N)
    yaw = np.zeros(N)
    yaw[0] = math.radians(20.0)
    change = cables.length_changes(pitch, yaw)
    # Every section's cables cross joint 1, so all of them change ...
    assert np.all(np.abs(change) > 1e-4)
    # ... by exactly joint 1's crossing at that cable's angle.
    for i in range(N):
        for k in range(3):
            expected = cables.crossing_length(0, i, k, 0.0, yaw[0]) - 2.0 * OFFSET
            assert change[i, k] == pytest.approx(expected, abs=1e-15)
    # Bending the last joint changes only the last section's cables.
    yaw[:] = 0.0
    pitch[-1] = math.radians(20.0)
    change = cables.length_changes(pitch, yaw)
    np.testing.assert_allclose(change[:-1], 0.0, atol=1e-15)
    assert np.all(np.abs(change[-1]) > 1e-4)


def test_round_trip_over_the_joint_range():
    cables = model()
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(300):
        pitch, yaw = random_angles(rng, N)
        solved_pitch, solved_yaw = cables.joint_angles(cables.cable_lengths(pitch, yaw))
        worst = max(worst, np.max(np.abs(solved_pitch - pitch)),
                    np.max(np.abs(solved_yaw - yaw)))
    assert worst < 1e-9


@pytest.mark.parametrize('max_bending', [0.0, 1e-8, math.radians(40.0)])
def test_round_trip_at_the_ends_of_the_range(max_bending):
    cables = model()
    for direction in np.linspace(-math.pi, math.pi, 13):
        link = np.array([math.cos(max_bending), math.sin(max_bending) * math.cos(direction),
                         math.sin(max_bending) * math.sin(direction)])
        yaw = np.full(N, math.atan2(link[1], link[0]))
        pitch = np.full(N, math.atan2(-link[2], math.hypot(link[0], link[1])))
        solved_pitch, solved_yaw = cables.joint_angles(cables.cable_lengths(pitch, yaw))
        np.testing.assert_allclose(solved_pitch, pitch, atol=1e-9)
        np.testing.assert_allclose(solved_yaw, yaw, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 12), seed=st.integers(0, 2**32 - 1),
       radius=st.floats(0.003, 0.02), offset=st.floats(0.004, 0.02))
def test_round_trip_any_geometry(n, seed, radius, offset):
    rng = np.random.default_rng(seed)
    cables = CableModel(n, radius, offset, rng.uniform(-math.pi, math.pi, n),
                        link_lengths=rng.uniform(0.05, 0.3, n))
    # The segment across a joint only stays clear of the joint centre while
    # h cos(theta / 2) > r sin(theta / 2); keep the range inside that for thin disks.
    max_bending = min(BENDING_RANGE, 1.6 * math.atan(offset / radius))
    pitch, yaw = random_angles(rng, n, max_bending)
    solved_pitch, solved_yaw = cables.joint_angles(cables.cable_lengths(pitch, yaw))
    np.testing.assert_allclose(solved_pitch, pitch, atol=1e-9)
    np.testing.assert_allclose(solved_yaw, yaw, atol=1e-9)


def test_per_section_parameters_and_batches():
    cables = CableModel(3, [0.008, 0.007, 0.006], [0.005, 0.006, 0.007], [0.0, 0.5, 1.0],
                        link_lengths=[0.2, 0.18, 0.16])
    rng = np.random.default_rng(11)
    batch = [random_angles(rng, 3) for _ in range(4)]
    pitch = np.stack([b[0] for b in batch])
    yaw = np.stack([b[1] for b in batch])
    lengths = cables.cable_lengths(pitch, yaw)
    assert lengths.shape == (4, 3, 3)
    for row in range(4):
        np.testing.assert_array_equal(lengths[row], cables.cable_lengths(pitch[row], yaw[row]))
        solved = cables.joint_angles(lengths[row])
        np.testing.assert_allclose(solved[0], pitch[row], atol=1e-9)
        np.testing.assert_allclose(solved[1], yaw[row], atol=1e-9)


def test_inconsistent_lengths_give_least_squares_angles():
    # A stretched cable (lengths no rigid joint gives) still yields close, finite angles.
    cables = model()
    pitch, yaw = random_angles(np.random.default_rng(5), N, math.radians(20.0))
    lengths = cables.cable_lengths(pitch, yaw)
    lengths[2, 1] += 1e-5
    solved_pitch, solved_yaw = cables.joint_angles(lengths)
    assert np.max(np.abs(solved_pitch - pitch)) < 2e-3
    assert np.max(np.abs(solved_yaw - yaw)) < 2e-3


def test_invalid_arguments():
    with pytest.raises(ValueError):
        CableModel(0, RADIUS, OFFSET, 0.0)
    with pytest.raises(ValueError):
        CableModel(3, [RADIUS, RADIUS], OFFSET, 0.0)
    with pytest.raises(ValueError):
        CableModel(3, -RADIUS, OFFSET, 0.0)
    with pytest.raises(ValueError):
        CableModel(3, RADIUS, 0.1, 0.0, link_lengths=0.15)
    cables = model()
    with pytest.raises(ValueError):
        cables.cable_lengths(np.zeros(5), np.zeros(5))
    with pytest.raises(ValueError):
        cables.joint_angles(np.zeros((N, 2)))
    with pytest.raises(ValueError):
        cables.joint_angles(np.full((N, 3), np.nan))


def test_servo_scaling_formula_and_round_trip():
    servo = ServoScaling(pulley_radius=0.01, gear_ratio=50.0, counts_per_rev=4096,
                         direction=1, zero_offset=1000.0, pretension=0.002)
    per_metre = 50.0 * 4096 / (2 * math.pi * 0.01)
    assert servo.counts_per_metre == pytest.approx(per_metre)
    # Straight body: the drive holds the pretension.
    assert servo.to_counts(0.0) == pytest.approx(1000.0 + per_metre * 0.002)
    # Pulling the cable in (negative length change) raises the counts for direction +1 ...
    assert servo.to_counts(-0.001) > servo.to_counts(0.0)
    # ... and lowers them for direction -1.
    reverse = ServoScaling(0.01, 50.0, 4096, direction=-1, zero_offset=1000.0,
                           pretension=0.002)
    assert reverse.to_counts(-0.001) < reverse.to_counts(0.0)
    changes = np.linspace(-0.01, 0.01, 21)
    for drive in (servo, reverse):
        np.testing.assert_allclose(drive.to_length_change(drive.to_counts(changes)), changes,
                                   atol=1e-15)
        counts = np.array([-5e5, 0.0, 123.0, 7e5])
        np.testing.assert_allclose(drive.to_counts(drive.to_length_change(counts)), counts,
                                   rtol=1e-12, atol=1e-9)


def test_feed_scaling_round_trip():
    feed = FeedScaling(counts_per_metre=200000.0, direction=-1, zero_offset=50.0)
    assert feed.to_counts(0.0) == pytest.approx(50.0)
    assert feed.to_counts(0.01) == pytest.approx(50.0 - 2000.0)
    x = np.linspace(0.0, 1.11, 7)
    np.testing.assert_allclose(feed.to_position(feed.to_counts(x)), x, atol=1e-15)
    with pytest.raises(ValueError):
        FeedScaling(0.0)
    with pytest.raises(ValueError):
        FeedScaling(1.0, direction=2)


def test_drive_limits_clamp():
    limits = DriveLimits(-100, 100)
    np.testing.assert_array_equal(limits.clamp([-200, 0, 150]), [-100, 0, 100])
    np.testing.assert_array_equal(limits.contains([-200, 0, 100]), [False, True, True])
    with pytest.raises(ValueError):
        DriveLimits(1, 0)


def test_cables_through_the_whole_chain_in_combination_with_servo():
    # The mock robot's chain: angles -> lengths -> counts -> lengths -> angles.
    cables = model()
    servo = ServoScaling(0.01, 50.0, 4096, 1, 0.0, 0.001)
    pitch, yaw = random_angles(np.random.default_rng(2), N)
    counts = servo.to_counts(cables.length_changes(pitch, yaw))
    lengths = cables.straight_lengths() + servo.to_length_change(counts)
    solved_pitch, solved_yaw = cables.joint_angles(lengths)
    np.testing.assert_allclose(solved_pitch, pitch, atol=1e-9)
    np.testing.assert_allclose(solved_yaw, yaw, atol=1e-9)
