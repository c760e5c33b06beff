"""
A 100 000-pose path accepted while the snake moves: how long, and are the steps on time.

The planner node's work, in its threads, without DDS: a step thread runs PlannerSession.step
every `step_period` (as the node's timer does) on an S-bend under way; meanwhile another
thread does what the path callback does with a serialized nav_msgs/Path of 100 000 poses
(read the positions from its bytes, validate, resample, join: conversions.py and
PlannerSession.submit_path). Measured: the time from the bytes to the accepted path, and how
late every step ran against its schedule while that went on. A path over max_path_poses is
timed too (max_path_poses = `poses`: refused from its pose count alone). What it leaves
out: DDS moving the 8 MB (another process, another thread), rclpy's executor.
"""

import gc
import threading
import time

import numpy as np

from snake_path_follower.core import scenarios

POSES = 100_000
STEP_PERIOD = 0.02


def serialized_path(points, frame_id='snake_base'):
    """Return the CDR bytes of a nav_msgs/Path through `points` (built untimed)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from rclpy.serialization import serialize_message

    msg = Path()
    msg.header.frame_id = frame_id
    poses = []
    for x, y, z in np.asarray(points, dtype=float).tolist():
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    msg.poses = poses
    return serialize_message(msg)


def measure(poses=POSES, step_period=STEP_PERIOD, trials=3):
    """Return the figures (dict) of `trials` large paths sent during a motion."""
    from snake_path_follower.nodes.conversions import PathMessageError, serialized_path_points
    from snake_path_follower.planning.planner_session import PlannerConfig, PlannerSession

    ideal = scenarios.s_bend()
    dense = np.asarray(ideal.resample(ideal.length / (poses - 1)).points)[:poses]
    data = serialized_path(dense)
    oversized = serialized_path(np.vstack([dense, dense[-1] + [[1e-5, 0.0, 0.0]]]))
    config = PlannerConfig(step_period=step_period, max_path_poses=max(poses, 2),
                           max_joint_speed=1.0 * 0.2 / step_period,
                           max_body_point_speed=0.2 * 0.2 / step_period)
    gc.collect()
    gc.freeze()
    accept_s, late_ms, refused_s = [], [], []
    for _ in range(trials):
        session = PlannerSession(config)
        session.warm_up()
        session.submit_path(np.asarray(ideal.resample(0.005).points))
        stop = threading.Event()
        lateness = []
        window = []

        def stepping():
            due = time.perf_counter()
            while not stop.is_set():
                due += step_period
                pause = due - time.perf_counter()
                if pause > 0.0:
                    time.sleep(pause)
                now = time.perf_counter()
                session.step()
                lateness.append((now, now - due))

        stepper = threading.Thread(target=stepping, daemon=True)
        stepper.start()
        time.sleep(5 * step_period)
        started = time.perf_counter()
        points = serialized_path_points(data, config.frame_id, config.max_path_poses)
        result = session.submit_path(points)
        accepted = time.perf_counter()
        window.append((started, accepted))
        try:
            serialized_path_points(oversized, config.frame_id, config.max_path_poses)
        except PathMessageError:
            refused_s.append(time.perf_counter() - accepted)
        # Steps scheduled during the work and the one after it.
        time.sleep(2 * step_period)
        stop.set()
        stepper.join()
        if not result.accepted:
            raise RuntimeError(f'the large path was not accepted: {result.reason}')
        accept_s.append(accepted - started)
        late_ms += [1e3 * late for at, late in lateness
                    if started <= at <= accepted + 1.5 * step_period]
    gc.unfreeze()
    return {
        'poses': int(poses),
        'bytes': len(data),
        'step_period_s': step_period,
        'trials': trials,
        'accept_median_s': float(np.median(accept_s)),
        'accept_max_s': float(np.max(accept_s)),
        'steps_during': len(late_ms),
        'step_late_max_ms': float(np.max(late_ms)) if late_ms else None,
        'oversized_refused_ms': 1e3 * float(np.max(refused_s)) if refused_s else None,
        'source': 'PlannerSession + conversions.serialized_path_points in threads, no DDS',
    }
