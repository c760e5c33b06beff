"""
What the demo measured, as figures and plots, computed from its rosbag2 recording (no ROS).

A run is what the bag holds: the planner's commands (`joint_commands`, `feed_command`), the
bridge's measured `joint_states`, the planner's `diagnostics` (state, per-step compute time)
and the `path` it followed (the deviation is judged against a scenario's own curve, of
which the published path is a resampling). `run_from_recording` turns the bag's messages
into time series, `summarise` into the figures the demo prints and writes to summary.json
(with the verdict of demo_verdict), `plot_*` into the paper's kind of figures (body envelope
over the path, joint angles and velocities, commanded against measured). `report` does all
of it for a bag, which is how `demo --from-bag BAG` recomputes a shared recording.
"""

import dataclasses
from dataclasses import dataclass, field
import json
import os

import numpy as np
from snake_path_follower.core import forward_kinematics, TargetPath
from snake_path_follower.core.kinematics import bending_of, FEED_JOINT, joint_names
from snake_path_follower.path_files import scenario_names, scenario_points
from snake_path_follower.tools import demo_verdict
from snake_path_follower.tools.recording import read_bag

# The demo's topics as the bag names them (the nodes run without a namespace).
COMMAND_TOPIC, FEED_TOPIC = '/joint_commands', '/feed_command'
MEASURED_TOPIC, DIAGNOSTICS_TOPIC, PATH_TOPIC = '/joint_states', '/diagnostics', '/path'
MARKER_TOPIC = '/planner/markers'
MIN_LAG_SEARCH = 0.5  # s: the longest lag the tracking fit tries, at least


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


@dataclass
class Run:
    """One run as the bag recorded it; times in s from the start of the recording."""

    commands: Series = field(default_factory=Series)
    feed: Series = field(default_factory=Series)
    measured: Series = field(default_factory=Series)
    compute_ms: list = field(default_factory=list)  # per step, sampled by the diagnostics
    planner_values: dict = field(default_factory=dict)  # the planner's last status values
    final_state: str = 'none'
    reached_done: bool = False
    wall_time: float = 0.0  # from the path's arrival to done (or to the last status)
    path_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    info: dict = field(default_factory=dict)  # what the demo kept in the bag's custom_data


def run_from_recording(recording):
    """Return the Run that a recording.Recording of the demo's topics holds."""
    start = recording.start_ns
    run = Run(info=dict(recording.run_info))

    def stamp(msg):
        return (msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec - start) * 1e-9

    for topic, series in ((COMMAND_TOPIC, run.commands), (FEED_TOPIC, run.feed),
                          (MEASURED_TOPIC, run.measured)):
        for _, msg in recording.messages.get(topic, ()):
            series.append(stamp(msg), msg.name, msg.position, msg.velocity)
    paths = recording.messages.get(PATH_TOPIC, ())
    if paths:
        run.path_points = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                                    for p in paths[-1][1].poses], dtype=float).reshape(-1, 3)
    begin = paths[0][0] if paths else start
    end = begin
    for log_time, msg in recording.messages.get(DIAGNOSTICS_TOPIC, ()):
        for status in msg.status:
            if status.name.startswith('planner'):
                _take_planner_status(run, status)
                if not run.reached_done:
                    end = log_time
                run.reached_done = run.reached_done or run.final_state == 'done'
    run.wall_time = max(0.0, (end - begin) * 1e-9)
    return run


def _take_planner_status(run, status):
    values = {item.key: item.value for item in status.values}
    run.planner_values = values
    run.final_state = values.get('state', status.message.split(':')[0].strip())
    compute = values.get('compute_time_ms')
    if compute not in (None, '') and run.final_state in ('following', 'retracting'):
        try:
            run.compute_ms.append(float(compute))
        except ValueError:
            pass


def summarise(run, link_lengths, joint_limit, thresholds=demo_verdict.Thresholds()):
    """Return the demo's figures and verdict as a JSON-ready dict (deg, mm, ms)."""
    summary = {'reached_done': bool(run.reached_done), 'final_state': run.final_state,
               'steps': 0, 'wall_time_s': round(float(run.wall_time), 3),
               'joint_limit_deg': round(float(np.degrees(joint_limit)), 4)}
    if run.commands.times and run.feed.times:
        _commanded_figures(summary, run, link_lengths)
        _measured_figures(summary, run, thresholds)
        summary['within_limits'] = bool(
            summary['max_commanded_bending_deg'] <= summary['joint_limit_deg'] + 1e-4
            and summary.get('max_measured_bending_deg', 0.0)
            <= summary['joint_limit_deg'] + thresholds.measured_limit_margin_deg)
    summary['thresholds'] = thresholds.as_dict()
    summary['failures'] = demo_verdict.failures(summary, thresholds)
    summary['ok'] = not summary['failures']
    return summary


def _commanded_figures(summary, run, link_lengths):
    """Add steps, commanded bending, deviation from the path, the planner's compute times."""
    c_time, c_pos, _ = run.commands.arrays()
    f_time, f_pos, _ = run.feed.arrays()
    c_pitch, c_yaw = split_joint_angles(run.commands.names, c_pos)
    steps = min(len(c_time), len(f_time))
    summary['steps'] = int(steps)
    summary['max_commanded_bending_deg'] = round(
        float(np.degrees(max_bending(c_pitch, c_yaw))), 4)
    desired = desired_points(run)
    if len(desired) >= 2:
        ideal = TargetPath(ideal_with_feed_axis(desired, sum(link_lengths)))
        bodies = body_points(f_pos[:steps, 0], c_pitch[:steps], c_yaw[:steps], link_lengths)
        tip_dev, body_dev = deviation_from(ideal, bodies)
        summary['tip_deviation_mm'] = round(tip_dev * 1e3, 4)
        summary['body_deviation_mm'] = round(body_dev * 1e3, 3)
    compute = run.compute_ms
    summary['planner_compute_ms_mean'] = _rounded(np.mean(compute) if compute else None)
    summary['planner_compute_ms_max'] = _rounded(np.max(compute) if compute else None)
    # The planner's own totals cover every step; the sampled values only some of them.
    for key, name in (('planner_compute_ms_mean', 'mean_compute_time_ms'),
                      ('planner_compute_ms_max', 'max_compute_time_ms'),
                      ('first_command_latency_ms', 'first_command_latency_ms')):
        try:
            summary[key] = round(float(run.planner_values[name]), 4)
        except (KeyError, ValueError):
            pass


def desired_points(run):
    """Return the path as the user gave it: a scenario's own curve, else the bag's path."""
    scenario = run.info.get('scenario')
    return scenario_points(scenario) if scenario in scenario_names() else run.path_points


def _measured_figures(summary, run, thresholds):
    """Measured bending, encoder period and jitter, tracking against the commands."""
    c_time, c_pos, _ = run.commands.arrays()
    m_time, m_pos, _ = run.measured.arrays()
    # The encoders are judged while the snake moves: before the first command the three
    # processes are still starting up and share the CPU with discovery.
    moving = (m_time >= c_time[0]) & (m_time <= c_time[-1] + 1.0)
    if not np.any(moving):
        return
    m_pitch, m_yaw = split_joint_angles(run.measured.names, m_pos[moving])
    summary['max_measured_bending_deg'] = round(
        float(np.degrees(max_bending(m_pitch, m_yaw))), 4)
    periods = np.diff(m_time[moving]) * 1e3
    if len(periods):
        summary['encoder_period_ms_mean'] = _rounded(np.mean(periods))
        summary['encoder_period_jitter_ms_p99'] = _rounded(
            np.percentile(np.abs(periods - thresholds.encoder_period_ms), 99))
    lag, rms, worst = tracking_error(c_time, c_pos, run.commands.names, m_time[moving],
                                     m_pos[moving], run.measured.names)
    summary['tracking_lag_ms'] = _rounded(lag * 1e3, 1)
    summary['tracking_lag_window_ms'] = _rounded(lag_search_window(c_time) * 1e3, 1)
    summary['tracking_error_deg_rms'] = _rounded(np.degrees(rms), 4)
    summary['tracking_error_deg_max'] = _rounded(np.degrees(worst))


def report(bag, output, link_lengths=None, joint_limit=None,
           thresholds=demo_verdict.Thresholds()):
    """
    Compute the summary and the plots of a demo bag; write them into `output`; return it.

    The geometry is the one the demo kept in the bag; link_lengths/joint_limit override it
    (for a bag recorded by other means).
    """
    run = run_from_recording(read_bag(bag))
    info = run.info
    link_lengths = [float(v) for v in (link_lengths or info.get('link_lengths') or [])]
    joint_limit = float(joint_limit if joint_limit is not None else info.get('joint_limit', 0))
    if not link_lengths or joint_limit <= 0.0:
        raise ValueError(f'{bag}: no link lengths and joint limit in the bag; give them')
    if 'joint_states_period' in info:
        thresholds = dataclasses.replace(
            thresholds, encoder_period_ms=float(info['joint_states_period']) * 1e3)
    summary = summarise(run, link_lengths, joint_limit, thresholds)
    summary.update({key: info[key] for key in ('path', 'step_period_s', 'speedup', 'can_trace')
                    if key in info})
    summary['bag'] = str(bag)
    os.makedirs(output, exist_ok=True)
    summary['plots'] = []
    if summary['steps']:
        summary['plots'] = plot_run(run, link_lengths, output, info.get('path', 'path'))
    with open(os.path.join(output, 'summary.json'), 'w') as stream:
        json.dump(summary, stream, indent=2)
    return summary


def plot_run(run, link_lengths, output, label):
    """Draw envelope.png and joints.png of a run into `output`; return their file names."""
    c_time, c_pos, _ = run.commands.arrays()
    f_time, f_pos, _ = run.feed.arrays()
    steps = min(len(c_time), len(f_time))
    pitch, yaw = split_joint_angles(run.commands.names, c_pos[:steps])
    bodies = body_points(f_pos[:steps, 0], pitch, yaw, link_lengths)
    envelope = os.path.join(output, 'envelope.png')
    joints = os.path.join(output, 'joints.png')
    plot_envelope(envelope, desired_points(run), bodies, measured_body_samples(run, link_lengths),
                  title=f'{label}: body at every step over the desired path')
    plot_joints(joints, run.commands, run.measured,
                title=f'{label}: joints, commanded (solid) and measured (dashed)')
    return [envelope, joints]


def measured_body_samples(run, link_lengths, count=12):
    """Return a few measured body poses (encoders + feed) for the envelope plot."""
    m_time, m_pos, _ = run.measured.arrays()
    names = run.measured.names
    if not len(m_time) or FEED_JOINT not in names:
        return []
    pitch, yaw = split_joint_angles(names, m_pos)
    feed = m_pos[:, names.index(FEED_JOINT)]
    picks = np.linspace(0, len(m_time) - 1, count).astype(int)
    return body_points(feed[picks], pitch[picks], yaw[picks], link_lengths)


def summary_lines(summary):
    """Return the summary as the demo prints it, one line per figure, the verdict last."""
    def optional(key, unit):
        value = summary.get(key)
        return 'n/a' if value is None else f'{value} {unit}'

    rows = [
        ('reached done', summary['reached_done']),
        ('steps', summary['steps']),
        ('wall time', f"{summary['wall_time_s']:.1f} s (path received to done)"),
        ('max commanded bending', optional('max_commanded_bending_deg', 'deg') +
         f" (limit {summary['joint_limit_deg']:.2f})"),
        ('max measured bending', optional('max_measured_bending_deg', 'deg')),
        ('tip deviation (commanded)', optional('tip_deviation_mm', 'mm')),
        ('body deviation (commanded)', optional('body_deviation_mm', 'mm')),
        ('planner compute per step', optional('planner_compute_ms_mean', 'ms mean') + ', ' +
         optional('planner_compute_ms_max', 'ms max')),
        ('path to first command', optional('first_command_latency_ms',
                                           'ms (inside the planner)')),
        ('encoder period', optional('encoder_period_ms_mean', 'ms mean') + ', ' +
         optional('encoder_period_jitter_ms_p99', 'ms p99 jitter')),
        ('tracking (measured vs commanded)',
         optional('tracking_error_deg_rms', 'deg RMS') + ', ' +
         optional('tracking_error_deg_max', 'deg max') + ', lag ' +
         optional('tracking_lag_ms', 'ms')),
        ('bag', summary.get('bag', 'n/a')),
        ('CAN trace', summary.get('can_trace', 'n/a')),
        ('plots', ', '.join(summary.get('plots', ())) or 'none'),
        ('result', 'OK' if summary['ok'] else 'FAILED'),
    ]
    rows += [('  failed', failure) for failure in summary['failures']]
    width = max(len(name) for name, _ in rows)
    return [f'  {name:<{width}}  {value}' for name, value in rows]


def ideal_with_feed_axis(points, body_length):
    """Return the ideal path with the feed axis behind the entry point (where the body starts)."""
    points = np.asarray(points, dtype=float)
    behind = np.array([[-body_length - 1.0, 0.0, 0.0]])
    return np.vstack([behind, points]) if np.linalg.norm(points[0]) < 1e-9 else points


def max_bending(pitch, yaw):
    """Largest bending angle (rad) over all samples and joints."""
    bending = bending_of(pitch, yaw)
    bending = bending[np.isfinite(bending)]  # joints without a reading yet are NaN
    return float(np.max(bending)) if bending.size else 0.0


def lag_search_window(c_time):
    """Return the longest lag (s) the tracking fit tries for commands sent at `c_time`."""
    period = float(np.median(np.diff(c_time))) if len(c_time) > 1 else 0.0
    return max(3.0 * period, MIN_LAG_SEARCH)


def tracking_error(c_time, c_pos, c_names, m_time, m_pos, m_names):
    """
    Return how the measured joints follow the commands: (lag s, RMS rad, max rad).

    A command is the arrangement to reach one step period after it is sent, and the drives
    and encoders add their own lag, so the measurement is compared with the commanded
    trajectory delayed by the lag that fits it best (searched in 5 ms steps up to three
    command periods, and at least up to MIN_LAG_SEARCH: the encoder period and the control
    cycle do not shrink with the demo's speed-up, and a loaded machine adds to them); the lag
    itself is part of the answer.
    """
    columns = [(c_names.index(name), m_names.index(name)) for name in c_names
               if name in m_names]
    if len(c_time) < 2 or len(m_time) == 0 or not columns:
        return float('nan'), float('nan'), float('nan')
    best = (float('nan'), float('inf'), float('nan'))
    for lag in np.arange(0.0, lag_search_window(c_time) + 1e-9, 0.005):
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
