"""
The CAN master's view as its snapshots hand it out: node health, measured joints and feed.

`Snapshot` is the thread-safe copy `DriveMaster.snapshot()` returns. `copy_samples` copies the
raw encoder and feed counts out of the node statuses (the master calls it under its `_lock`);
`measure` turns them into SI units outside it, by the configuration's scalings (encoder counts
<-> rad, feed counts <-> m), velocities over whole SYNC periods (`node_health.sample_interval`).
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.cable_model import EncoderScaling, FeedScaling
from snake_path_follower.hardware.node_health import NodeHealth, sample_interval
from snake_path_follower.hardware.setpoints import SetpointStatus


@dataclass
class Snapshot:
    """Thread-safe copy of the master's view, taken by `DriveMaster.snapshot`."""

    time: float
    nodes: list
    drive_state: list
    goal: str
    motion_allowed: bool
    hold_reason: str
    joint_positions: np.ndarray  # measured (encoders), planner order, NaN when unknown
    joint_velocities: np.ndarray
    feed: float
    feed_velocity: float
    sample_time: Optional[float]  # monotonic time of the newest encoder sample
    sync_running: bool
    send_errors: int
    last_send_error: str
    late_cycles: int
    setpoints: Optional[SetpointStatus] = None  # None only before a generator reports
    bus_faults: list = field(default_factory=list)  # 'SYNC send failing: ...', ...
    sync_errors: int = 0
    rpdo_errors: int = 0
    largest_receive_delay: float = 0.0  # s, frame receive time to its processing
    largest_frame_gap: float = 0.0  # s, between a node's consecutive heartbeats (bus time)
    settle_fault: str = ''  # drives that did not reach their held targets in SETTLE_TIMEOUT


@dataclass
class Samples:
    """Raw samples of one snapshot: encoder channels in planner order, the feed drive."""

    raw: np.ndarray  # counts of every channel, NaN where none yet
    previous: np.ndarray  # the sample before, NaN where none
    intervals: np.ndarray  # s between the two, NaN where stale or unknown
    feed_counts: Optional[int]
    feed_previous: Optional[int]
    feed_interval: Optional[float]
    sample_time: Optional[float]  # monotonic time of the newest encoder sample


def copy_samples(health: NodeHealth, now: float, config: BusConfig) -> Samples:
    """Copy the samples out of the node statuses (under the lock that guards `health`)."""
    n = len(health.encoders)
    encoder_period = config.control_period * int(config.encoder_sync_divider)
    raw = np.full(2 * n, np.nan)
    previous = np.full(2 * n, np.nan)
    dt = np.full(2 * n, np.nan)
    for j, e in enumerate(health.encoders):
        if e.pitch is not None:
            raw[2 * j], raw[2 * j + 1] = e.pitch, e.yaw
        if e.previous_pitch is not None:
            previous[2 * j], previous[2 * j + 1] = e.previous_pitch, e.previous_yaw
            interval = sample_interval(e, now, encoder_period, config.encoder_timeout)
            if interval is not None:  # else: stale, velocity 0
                dt[2 * j:2 * j + 2] = interval
    feed_drive = health.drives[-1]
    times = [e.pdo_time for e in health.encoders if e.pdo_time is not None]
    return Samples(raw, previous, dt, feed_drive.position, feed_drive.previous_position,
                   sample_interval(feed_drive, now, config.control_period,
                                   config.drive_timeout),
                   max(times) if times else None)


@dataclass(frozen=True)
class Measurement:
    """The measurement's part of a Snapshot, in SI units."""

    joint_positions: np.ndarray  # rad, planner order, NaN when unknown
    joint_velocities: np.ndarray  # rad/s
    feed: float  # m, NaN when unknown
    feed_velocity: float  # m/s
    sample_time: Optional[float]  # monotonic time of the newest encoder sample


def measure(samples: Samples, encoders: EncoderScaling, feed: FeedScaling) -> Measurement:
    """Return the Snapshot fields of the measurement: joints (rad, rad/s) and feed (m, m/s)."""
    counts, previous = samples.feed_counts, samples.feed_previous
    feed_velocity = 0.0
    if counts is not None and previous is not None and samples.feed_interval:
        feed_velocity = float(feed.to_velocity(counts - previous, samples.feed_interval))
    return Measurement(
        joint_positions=encoders.to_angles(samples.raw),
        joint_velocities=encoders.to_rates(samples.raw - samples.previous, samples.intervals),
        feed=float(feed.to_position(counts)) if counts is not None else float('nan'),
        feed_velocity=feed_velocity, sample_time=samples.sample_time)
