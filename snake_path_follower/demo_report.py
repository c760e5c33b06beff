"""
What the demo measured, as figures and plots (numpy and matplotlib, no ROS).

A run is a set of time series taken off the topics: the planner's commands (`joint_commands`,
`feed_command`), the bridge's measured `joint_states`, and the planner's per-step compute time.
`summarise` turns them into the figures the demo prints and writes to summary.json; `plot_*`
draw the paper's kind of figures (body envelope over the path, joint angles and velocities,
commanded against measured).
"""

from dataclasses import dataclass, field

import numpy as np
from snake_path_follower.core import forward_kinematics, TargetPath
from snake_path_follower.core.kinematics import bending_of, joint_names


@dataclass
class Series:
    """Samples of one JointState topic: times (s from the start), positions, velocities."""

    names: list = field(default_factory=list)
    times: list = field(default_factory=list)
    positions: list = field(default_factory=list)
    velocities: list = field(default_factory=list)

    def append(self, time, names, positions, velocities):
        if not self.names:
            self.names = list(names)
        if list(names) != self.names or len(positions) != len(self.names):
            return  # a message of another layout (never expected): keep the series consistent
        self.times.append(time)
        self.positions.append(list(positions))
        self.velocities.append(list(velocities) if len(velocities) == len(positions)
                               else [np.nan] * len(positions))

    def arrays(self):
        """Return times (k,), positions (k, m), velocities (k, m) as arrays."""
        width = len(self.names)
        return (np.asarray(self.times, dtype=float),
                np.asarray(self.positions, dtype=float).reshape(-1, width),
                np.asarray(self.velocities, dtype=float).reshape(-1, width))


def split_joint_angles(names, positions):
    """Return (pitch, yaw) arrays (k, n) from columns named joint_<i>_pitch / joint_<i>_yaw."""
    count = sum(1 for name in names if name.endswith('_pitch'))
    columns = [names.index(name) for name in joint_names(count)]
    pitch_cols, yaw_cols = columns[0::2], columns[1::2]
    return positions[:, pitch_cols], positions[:, yaw_cols]


def body_points(feed, pitch, yaw, link_lengths):
    """Joint points of every sample (k, n + 1, 3) by forward kinematics."""
    return np.array([forward_kinematics(d, p, y, link_lengths)
                     for d, p, y in zip(feed, pitch, yaw)])


def deviation_from(path, bodies, samples_per_link=8):
    """Max distance of the tips and of all body points (along the links) from `path`, in m."""
    fractions = np.linspace(0.0, 1.0, samples_per_link + 1)
    tip = max((path.distance_to(body[-1]) for body in bodies), default=0.0)
    body = 0.0
    for joints in bodies:
        inside = joints[:-1, None, :] + fractions[None, :, None] * np.diff(joints, axis=0)[:, None]
        body = max(body, max(path.distance_to(point) for point in inside.reshape(-1, 3)))
    return tip, body


def summarise(commands, feed_commands, measured, compute_ms, ideal_points, link_lengths,
              joint_limits, reached_done, wall_time):
    """
    Return the demo's figures as a JSON-ready dict (angles in deg, lengths in mm).

    joint_limits: one cone limit per joint (rad), or one for all.
    """
    joint_limits = np.asarray(joint_limits, dtype=float)
    ideal = TargetPath(ideal_with_feed_axis(ideal_points, sum(link_lengths)))
    c_time, c_pos, c_vel = commands.arrays()
    f_time, f_pos, _ = feed_commands.arrays()
    m_time, m_pos, m_vel = measured.arrays()
    c_pitch, c_yaw = split_joint_angles(commands.names, c_pos)
    steps = min(len(c_time), len(f_time))
    bodies = body_points(f_pos[:steps, 0], c_pitch[:steps], c_yaw[:steps], link_lengths)
    tip_dev, body_dev = deviation_from(ideal, bodies)
    commanded_bend = max_bending(c_pitch, c_yaw)
    summary = {
        'reached_done': bool(reached_done),
        'steps': int(steps),
        'wall_time_s': round(float(wall_time), 3),
        'joint_limit_deg': round(float(np.degrees(np.max(joint_limits))), 4),
        'max_commanded_bending_deg': round(float(np.degrees(commanded_bend)), 4),
        'tip_deviation_mm': round(tip_dev * 1e3, 4),
        'body_deviation_mm': round(body_dev * 1e3, 3),
        'planner_compute_ms_mean': _rounded(np.mean(compute_ms) if compute_ms else None),
        'planner_compute_ms_max': _rounded(np.max(compute_ms) if compute_ms else None),
    }
    # The encoders are judged while the snake moves: before the first command the three
    # processes are still starting up and share the CPU with discovery.
    moving = (m_time >= c_time[0]) & (m_time <= c_time[-1] + 1.0) if len(c_time) else m_time < 0
    if np.any(moving):
        m_pitch, m_yaw = split_joint_angles(measured.names, m_pos[moving])
        periods = np.diff(m_time[moving]) * 1e3
        summary.update({
            'max_measured_bending_deg': round(float(np.degrees(max_bending(m_pitch, m_yaw))), 4),
            'encoder_period_ms_mean': _rounded(np.mean(periods) if len(periods) else None),
            'encoder_period_jitter_ms_p99': _rounded(
                np.percentile(np.abs(periods - 50.0), 99) if len(periods) else None),
        })
        lag, rms, worst = tracking_error(c_time, c_pos, commands.names, m_time[moving],
                                         m_pos[moving], measured.names)
        summary.update({
            'tracking_lag_ms': _rounded(lag * 1e3, 1),
            'tracking_error_deg_rms': _rounded(np.degrees(rms), 4),
            'tracking_error_deg_max': _rounded(np.degrees(worst)),
        })
    limit_margin = np.radians(1e-6)
    summary['within_limits'] = bool(
        _within(c_pitch, c_yaw, joint_limits, limit_margin)
        and (not np.any(moving) or _within(m_pitch, m_yaw, joint_limits, 1e-3)))
    summary['ok'] = bool(summary['reached_done'] and summary['within_limits'] and steps > 0)
    return summary


def ideal_with_feed_axis(points, body_length):
    """Return the ideal path with the feed axis behind the entry point (where the body starts)."""
    points = np.asarray(points, dtype=float)
    behind = np.array([[-body_length - 1.0, 0.0, 0.0]])
    return np.vstack([behind, points]) if np.linalg.norm(points[0]) < 1e-9 else points


def _within(pitch, yaw, limits, margin):
    """Tell whether every sample of every joint bends within its own limit (+ margin)."""
    bending = np.nan_to_num(bending_of(pitch, yaw))  # joints without a reading yet are NaN
    return bool(np.all(bending <= limits + margin))


def max_bending(pitch, yaw):
    """Largest bending angle (rad) over all samples and joints."""
    bending = bending_of(pitch, yaw)
    bending = bending[np.isfinite(bending)]  # joints without a reading yet are NaN
    return float(np.max(bending)) if bending.size else 0.0


def tracking_error(c_time, c_pos, c_names, m_time, m_pos, m_names):
    """
    Return how the measured joints follow the commands: (lag s, RMS rad, max rad).

    A command is the arrangement to reach one step period after it is sent, and the drives
    and encoders add their own lag, so the measurement is compared with the commanded
    trajectory delayed by the lag that fits it best (searched in 5 ms steps up to three
    command periods); the lag itself is part of the answer.
    """
    columns = [(c_names.index(name), m_names.index(name)) for name in c_names
               if name in m_names]
    if len(c_time) < 2 or len(m_time) == 0 or not columns:
        return float('nan'), float('nan'), float('nan')
    period = float(np.median(np.diff(c_time)))
    best = (float('nan'), float('inf'), float('nan'))
    for lag in np.arange(0.0, 3.0 * period + 1e-9, 0.005):
        inside = (m_time - lag >= c_time[0]) & (m_time - lag <= c_time[-1])
        if np.count_nonzero(inside) < 3:
            continue
        errors = np.array([
            m_pos[inside, m] - np.interp(m_time[inside] - lag, c_time, c_pos[:, c])
            for c, m in columns])
        rms = float(np.sqrt(np.nanmean(errors ** 2)))
        if rms < best[1]:
            best = (float(lag), rms, float(np.nanmax(np.abs(errors))))
    return best


def _rounded(value, digits=3):
    if value is None or not np.isfinite(value):
        return None
    return round(float(value), digits)


def plot_envelope(filename, ideal_points, bodies, measured_bodies=(), title=''):
    """Draw every commanded body pose over the path (the paper's Figures 13-14)."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot

    ideal_mm = np.asarray(ideal_points) * 1e3
    planar = np.ptp(ideal_mm[:, 2]) < 1e-6 and all(
        np.ptp(np.asarray(body)[:, 2]) < 1e-6 for body in bodies)
    figure = pyplot.figure(figsize=(9, 7), dpi=110)
    axes = figure.add_subplot(111) if planar else figure.add_subplot(111, projection='3d')

    # Frame the path and a short stretch of the feed axis behind the entry point; the rest of
    # the body lies straight on the axis and would only shrink the interesting part.
    low = np.minimum(ideal_mm.min(axis=0), [-250.0, 0.0, 0.0]) - 40.0
    high = ideal_mm.max(axis=0) + 40.0

    def draw(points, **style):
        points = np.array(points, dtype=float) * 1e3
        # Behind the entry point the body lies on the feed axis: cut it at the frame's edge
        # (3D axes do not clip what lies outside them).
        points[:, 0] = np.maximum(points[:, 0], low[0])
        if planar:
            return axes.plot(points[:, 0], points[:, 1], **style)
        return axes.plot(points[:, 0], points[:, 1], points[:, 2], **style)

    for index, body in enumerate(bodies):
        draw(body, color='tab:blue', alpha=0.25, linewidth=0.8,
             label='commanded body (every step)' if index == 0 else None)
    for index, body in enumerate(measured_bodies):
        draw(body, color='tab:orange', alpha=0.5, linewidth=0.8,
             label='measured body (encoders)' if index == 0 else None)
    if len(bodies):
        last = np.asarray(bodies[-1])
        draw(last, color='tab:blue', marker='o', markersize=4, linewidth=2.0,
             label='final pose, joints')
    draw(np.asarray(ideal_points), color='black', linewidth=1.8, label='desired path')
    axes.set_xlabel('x (mm)')
    axes.set_ylabel('y (mm)')
    axes.set_xlim(low[0], high[0])
    axes.set_ylim(low[1], high[1])
    if planar:
        axes.set_aspect('equal')
        axes.grid(True, alpha=0.3)
    else:
        axes.set_zlim(low[2], high[2])
        axes.set_box_aspect(high - low)  # equal scale on the three axes
        from matplotlib.ticker import MaxNLocator
        extent = high - low
        for axis, size in zip((axes.xaxis, axes.yaxis, axes.zaxis), extent):
            # A thin axis of an equal-scale box gets few ticks, or its labels overlap.
            axis.set_major_locator(MaxNLocator(max(2, int(8 * size / extent.max()))))
        axes.set_zlabel('z (mm)')
    axes.set_title(title or 'Body envelope over the path')
    legend = axes.legend(loc='best')
    # matplotlib >= 3.7 names it legend_handles; Ubuntu 24.04's 3.6 legendHandles.
    for handle in getattr(legend, 'legend_handles', None) or legend.legendHandles:
        handle.set_alpha(1.0)
    figure.tight_layout()
    figure.savefig(filename)
    pyplot.close(figure)


def plot_joints(filename, commands, measured, title=''):
    """Joint angles and velocities over time, commanded against measured (Figures 18-19)."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot
    from matplotlib.lines import Line2D

    c_time, c_pos, c_vel = commands.arrays()
    m_time, m_pos, m_vel = measured.arrays()
    figure, grid = pyplot.subplots(2, 2, figsize=(13, 8), dpi=110, sharex=True)
    colours = pyplot.get_cmap('tab10')
    count = sum(1 for name in commands.names if name.endswith('_pitch'))
    for column, axis_name in enumerate(('pitch', 'yaw')):
        for joint in range(1, count + 1):
            name = f'joint_{joint}_{axis_name}'
            colour = colours((joint - 1) % 10)
            i = commands.names.index(name)
            grid[0, column].plot(c_time, np.degrees(c_pos[:, i]), color=colour, linewidth=1.4)
            grid[1, column].plot(c_time, np.degrees(c_vel[:, i]), color=colour, linewidth=1.4)
            if name in measured.names:
                j = measured.names.index(name)
                grid[0, column].plot(m_time, np.degrees(m_pos[:, j]), color=colour,
                                     linestyle='--', linewidth=1.0)
                grid[1, column].plot(m_time, np.degrees(m_vel[:, j]), color=colour,
                                     linestyle='--', linewidth=1.0)
        grid[0, column].set_title(f'{axis_name} angles')
        grid[0, column].set_ylabel(f'{axis_name} (deg)')
        grid[1, column].set_title(f'{axis_name} velocities')
        grid[1, column].set_ylabel(f'{axis_name} rate (deg/s)')
        grid[1, column].set_xlabel('time (s)')
        for axes in grid[:, column]:
            axes.grid(True, alpha=0.3)
    handles = [Line2D([], [], color=colours((j - 1) % 10), label=f'joint {j}')
               for j in range(1, count + 1)]
    handles += [Line2D([], [], color='grey', label='commanded (planner)'),
                Line2D([], [], color='grey', linestyle='--', label='measured (encoders)')]
    figure.suptitle(title or 'Joint angles and velocities', y=0.985)
    figure.legend(handles=handles, loc='upper center', bbox_to_anchor=(0.5, 0.955),
                  ncol=min(len(handles), 8), frameon=False)
    figure.tight_layout(rect=(0, 0, 1, 0.91))
    figure.savefig(filename)
    pyplot.close(figure)
