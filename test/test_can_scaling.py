"""Counts <-> SI units of the master (`cable_model.EncoderScaling`, `FeedScaling`)."""

import numpy as np
import pytest
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.cable_model import EncoderScaling, FeedScaling


def test_encoder_scaling_round_trips_and_rezeroes():
    scaling = EncoderScaling(1000.0, [1, -1, 1, -1], [10, 20, -30, 0])
    angles = np.array([0.1, -0.2, 0.3, 0.0])
    counts = scaling.to_counts(angles)
    assert np.allclose(counts, [110, 220, 270, 0])
    assert np.allclose(scaling.to_angles(counts), angles)
    assert np.isnan(scaling.to_angles([np.nan, 0, 0, 0])[0])
    zeroed = scaling.rezeroed(counts)
    assert np.allclose(zeroed.to_angles(counts), 0.0)
    assert np.allclose(scaling.zero_offsets, [10, 20, -30, 0])  # the original is unchanged
    with pytest.raises(ValueError):
        EncoderScaling(0.0, [1], [0])
    with pytest.raises(ValueError):
        EncoderScaling(1.0, [1, 1], [0])


def test_encoder_rates_are_zero_without_an_interval():
    scaling = EncoderScaling(1000.0, [1, -1], [0, 0])
    rates = scaling.to_rates(np.array([10.0, 10.0]), np.array([0.01, np.nan]))
    assert np.allclose(rates, [1.0, 0.0])
    assert np.allclose(scaling.to_rates(np.array([np.nan, 5.0]), np.array([0.01, 0.0])), 0.0)


def test_feed_velocity_is_the_inverse_scale_per_second():
    feed = FeedScaling(2000.0, direction=-1, zero_offset=50.0)
    assert feed.to_velocity(-40.0, 0.02) == pytest.approx(1.0)
    assert float(feed.to_position(feed.to_counts(0.25))) == pytest.approx(0.25)


def test_the_configuration_builds_the_encoder_scaling():
    config = BusConfig.from_dict({})
    scaling = config.encoder_scaling()
    assert scaling.counts_per_rad == config.encoder_counts_per_rad
    assert len(scaling.directions) == 2 * config.n_sections
