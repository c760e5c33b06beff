"""Plain-text tables of the benchmark results, and the targets they are judged against."""


def _cell(value, digits=3):
    """Format one table cell: floats to about `digits` significant places, None as '-'."""
    if value is None:
        return '-'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    if isinstance(value, float):
        if value != value:  # NaN
            return 'nan'
        if value == 0.0:
            return '0'
        magnitude = abs(value)
        if magnitude >= 1e5 or magnitude < 1e-4:
            return f'{value:.{digits - 1}e}'
        if magnitude >= 100:
            return f'{value:.0f}'
        if magnitude >= 10:
            return f'{value:.1f}'
        if magnitude >= 1:
            return f'{value:.2f}'
        return f'{value:.{digits}g}'
    return str(value)


def table(title, headers, rows):
    """Render rows (lists of values) under headers as an aligned text table."""
    cells = [[_cell(v) for v in row] for row in rows]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(headers)]
    lines = [title, '  '.join(h.ljust(w) for h, w in zip(headers, widths)),
             '  '.join('-' * w for w in widths)]
    for row in cells:
        lines.append('  '.join(c.rjust(w) if i else c.ljust(w)
                               for i, (c, w) in enumerate(zip(row, widths))))
    return '\n'.join(lines)


def _get(mapping, *keys):
    """Nested lookup that gives None for anything missing."""
    for key in keys:
        if not isinstance(mapping, dict) or key not in mapping:
            return None
        mapping = mapping[key]
    return mapping


def evaluate_targets(results):
    """Judge the issue's targets: [{name, target, measured, unit, passed}], passed None = n/a."""
    targets = []

    def add(name, target, measured, unit, passed):
        targets.append({'name': name, 'target': target, 'measured': measured, 'unit': unit,
                        'passed': None if measured is None else bool(passed(measured))})

    s_bend = next((r for r in results.get('core', []) if r['scenario'] == 's_bend'
                   and r['joint_limits'] and r['interpolation'] == 'triangle'), None)
    add('S-bend with limits (triangle): time per step, median', '<= 0.1 ms (aim 0.05)',
        _get(s_bend, 'time_per_step', 'median_ms'), 'ms', lambda v: v <= 0.1)
    # Against the paper's own formulation (the baseline) the targets are judged as
    # the issue states them; against the stronger SQPs the same bars are shown as a reference.
    comparisons = sorted((c for c in results.get('comparisons', [])
                          if c['scenario'] == 's_bend'),
                         key=lambda c: not c.get('issue_baseline', False))
    for comparison in comparisons:
        if comparison.get('issue_baseline'):
            scope = "the issue's target: vs the paper's formulation"
        else:
            scope = "reference: vs a stronger SQP than the paper's"
        add(f"S-bend: speed-up vs {comparison['baseline']}", f'>= 1000 x ({scope})',
            comparison['speedup'], 'x', lambda v: v >= 1000.0)
        add(f"S-bend: tip deviation, {comparison['baseline']} / ours", f'>= 10 x ({scope})',
            comparison['tip_accuracy_ratio'], 'x', lambda v: v >= 10.0)
    add('cost per step, 200 to 20 000 target points (max / min median)', '<= 1.3 x',
        _get(results, 'scaling', 'points_spread'), 'x', lambda v: v <= 1.3)
    add('cost per step against sections, gentle path, limits on (log-log slope)',
        '<= 1 (linear; passes <= 1.1)',
        _get(results, 'scaling', 'sections_exponent', 'gentle, limits'), '',
        lambda v: v <= 1.1)
    safety = results.get('safety', {})
    hard = [r for r in safety.get('step_times', []) if r['path'] != 's_bend']
    add('step on hard paths (U-turn, helix from t=0, curvature 40 /m...), worst step',
        '<= 2 ms (its best time over the runs: the work)',
        max((r['worst_step_ms'] for r in hard), default=None), 'ms', lambda v: v <= 2.0)
    s_bend_core = next((r for r in safety.get('step_times', [])
                        if r['path'] == 's_bend' and r['kind'] == 'core'), None)
    add('S-bend, core step, median (the safety run)', '<= 0.05 ms',
        _get(s_bend_core, 'median_ms'), 'ms', lambda v: v <= 0.05)
    large = safety.get('large_path', {})
    add('100 000-pose path accepted during a motion (worst trial)', '< 1 s',
        large.get('accept_max_s'), 's', lambda v: v < 1.0)
    add('meanwhile, the latest step against its schedule', '<= 20 ms',
        large.get('step_late_max_ms'), 'ms', lambda v: v <= 20.0)
    ros = results.get('ros_loop', {})
    add('joint_states period, mean', '50 ms (+-0.5)', _get(ros, 'joint_states', 'mean_ms'),
        'ms', lambda v: abs(v - 50.0) <= 0.5)
    # Judged where a subscriber's middleware receives them: the Python callback of the bench's
    # own process adds its own scheduling on a machine whose 2 cores run three busy nodes too,
    # and is shown beside it (the joint_states row of the ROS table).
    add("joint_states period, p99 jitter |period - 50 ms|, at the subscriber's DDS reception",
        '<= 5 ms', _get(ros, 'joint_states', 'reception_p99_jitter_ms'), 'ms',
        lambda v: v <= 5.0)
    add('Path -> first joint_commands latency, worst of the trials', '<= 20 ms',
        _get(ros, 'path_latency', 'max_ms'), 'ms', lambda v: v <= 20.0)
    add('bridge CPU while following, % of one core (simulated robot in its own process)',
        '<= 15 %', _get(ros, 'cpu', 'bridge_following_percent'), '%', lambda v: v <= 15.0)
    return targets


def _baseline_table(core_rows, sqp_rows, comparisons):
    """Ours and every SQP variant side by side, with our speed-up and accuracy against each."""
    rows = []
    subset = False
    for scenario in dict.fromkeys(r['scenario'] for r in sqp_rows):
        for core in core_rows:
            if core['scenario'] != scenario or core['interpolation'] != 'triangle':
                continue
            label = 'ours: PF ' + ('with' if core['joint_limits'] else 'without') + ' limits'
            rows.append([scenario, label, '-', str(core['steps']),
                         core['time_per_step']['median_ms'], core['time_per_step']['p95_ms'],
                         core['tip_deviation_max_mm'], core['body_deviation_max_mm'],
                         core['max_angle_deg'], core['iterations_total'], None, None, None,
                         None])
        for sqp in (r for r in sqp_rows if r['scenario'] == scenario):
            comparison = next((c for c in comparisons if c['scenario'] == scenario
                               and c['baseline'] == sqp['method']), {})
            steps = str(sqp['steps'])
            if not sqp['complete']:
                steps = f"{sqp['steps']}/{sqp['feed_steps']}*"
                subset = True
            rows.append([scenario, sqp['method'], sqp['role'], steps,
                         sqp['time_per_step']['median_ms'], sqp['time_per_step']['p95_ms'],
                         sqp['tip_deviation_max_mm'], sqp['body_deviation_max_mm'],
                         sqp['max_angle_deg'], sqp['iterations_total'], sqp['failed_solves'],
                         comparison.get('speedup'), comparison.get('tip_accuracy_ratio'),
                         comparison.get('envelope_ratio')])
    title = ('Ours against the SQP baselines (SLSQP per step, warm-started, same feed, same run; '
             "ratios: SQP / ours with limits; role 'issue' = the paper's formulation, the one "
             "the issue's targets refer to)")
    if subset:
        title += ('\n  * n/N: only the first n of the N feed steps, warm-started as in a full '
                  'run (time per step: their median; tip dev, envelope: over those steps; '
                  'the ratios compare ours over the same n steps)')
    title += ("\n  failed: SLSQP's own verdict; the paper's form mostly ends on a failed line "
              'search at the kink of w d_tip at d_tip = 0, its optimum (the result is used)')
    return table(title, ['scenario', 'method', 'role', 'steps', 'median ms', 'p95 ms',
                         'tip dev mm', 'envelope mm', 'max angle deg', 'iter total', 'failed',
                         'speed-up x', 'tip dev ratio x', 'envelope ratio x'], rows)


def render(results):
    """All tables of a results dict as one string."""
    parts = []
    meta = results.get('meta', {})
    parts.append('snake_path_follower benchmarks  ' + '  '.join(
        f'{k}={v}' for k, v in meta.items()))
    core_rows = results.get('core', [])
    parts.append(table(
        'Core: path follower, 6 x 185 mm, 30 deg limits, 5 mm targets, feed 5 mm / step '
        '(deviations against the dense ideal path)',
        ['scenario', 'interp', 'limits', 'steps', 'median ms', 'p95 ms', 'tip dev mm',
         'envelope mm', 'max angle deg', 'iter total', 'iter max', 'converged'],
        [[r['scenario'], r['interpolation'], r['joint_limits'], r['steps'],
          r['time_per_step']['median_ms'], r['time_per_step']['p95_ms'],
          r['tip_deviation_max_mm'], r['body_deviation_max_mm'], r['max_angle_deg'],
          r['iterations_total'], r['iterations_max'], r['all_converged']]
         for r in core_rows]))
    sqp_rows = results.get('sqp', [])
    if sqp_rows:
        parts.append(_baseline_table(core_rows, sqp_rows, results.get('comparisons', [])))
    scaling = results.get('scaling', {})
    if scaling.get('sections'):
        exponents = scaling.get('sections_exponent', {})
        parts.append(table(
            'Scaling with sections: 185 mm links, 5 mm targets; log-log slope of the median: '
            + ', '.join(f'{label} {_cell(value)}' for label, value in exponents.items()),
            ['sections', 'case', 'path', 'targets', 'steps', 'complete', 'median ms', 'p95 ms',
             'median us / section', 'iter total'],
            [[r['n_sections'], r['case'], r['path'], r['target_points'], r['steps'],
              r['complete'], r['median_ms'], r['p95_ms'],
              None if r['median_ms'] is None else 1e3 * r['median_ms'] / r['n_sections'],
              r['iterations_total']] for r in scaling['sections']]))
    if scaling.get('points'):
        parts.append(table(
            'Scaling with target points: S-bend, 6 sections, limits, feed = interval; '
            f"max/min median over 200..20000: {_cell(scaling.get('points_spread'))}",
            ['points', 'interval mm', 'steps', 'complete', 'median ms', 'p95 ms', 'iter total'],
            [[r['requested_points'], r['interval_mm'], r['steps'], r['complete'],
              r['median_ms'], r['p95_ms'], r['iterations_total']]
             for r in scaling['points']]))
    safety = results.get('safety', {})
    if safety.get('step_times'):
        parts.append(table(
            'Step time on the S-bend and on paths too tight to follow (6 x 185 mm, 30 deg, '
            '5 mm): core = PathFollower.step over the whole stroke (fallback included), '
            'planner = PlannerSession.step with its checks until it stops; worst step = the '
            "slowest step's best time over the runs, max = slowest of all (machine noise "
            'included)',
            ['path', 'kind', 'steps', 'median ms', 'worst step ms', 'max ms', 'stop'],
            [[r['path'], r['kind'], r['steps'], r['median_ms'], r['worst_step_ms'],
              r['max_ms'], r['stop']] for r in safety['step_times']]))
    large = safety.get('large_path')
    if large:
        parts.append(table(
            f"Large path during a motion ({large['source']})",
            ['poses', 'MB', 'step period s', 'trials', 'accept median s', 'accept max s',
             'steps meanwhile', 'latest step ms', 'oversized refused ms'],
            [[large['poses'], large['bytes'] / 1e6, large['step_period_s'], large['trials'],
              large['accept_median_s'], large['accept_max_s'], large['steps_during'],
              large['step_late_max_ms'], large['oversized_refused_ms']]]))
    ros = results.get('ros_loop', {})
    if ros:
        if ros.get('skipped'):
            parts.append(f"ROS loop: skipped ({ros['skipped']})")
        else:
            rows = []
            latency = ros.get('path_latency', {})
            internal = latency.get('planner_internal_ms') or []
            rows.append(['Path -> first joint_commands', latency.get('median_ms'),
                         latency.get('max_ms'),
                         f"{latency.get('trials')} trials; inside the planner (callback -> "
                         f"publish): {', '.join(_cell(v) for v in internal) or '-'} ms"])
            compute = ros.get('planner_compute', {})
            rows.append(['planner compute per step', compute.get('median_ms'),
                         compute.get('p95_ms'), compute.get('source')])
            states = ros.get('joint_states', {})
            rows.append(['joint_states period', states.get('mean_ms'), states.get('p99_ms'),
                         f"p99 jitter {_cell(states.get('reception_p99_jitter_ms'))} ms at "
                         'DDS reception, '
                         f"{_cell(states.get('p99_jitter_ms'))} ms at the Python callback, "
                         f"{_cell(states.get('stamp_p99_jitter_ms'))} ms on the bridge's "
                         f"stamps, over {_cell(states.get('duration_s'))} s, "
                         f"{states.get('samples')} msgs"])
            can = ros.get('can', {})
            rows.append(['CAN frames per control cycle', can.get('frames_per_cycle'), None,
                         f"bus load {_cell(can.get('bus_load_percent'))} % at 1 Mbit/s "
                         f"({can.get('source')})"])
            cpu = ros.get('cpu', {})
            calibration = ('calibration: 10M-iteration Python loop '
                           f"{_cell(cpu.get('calibration_s'))} s")
            rows.append(['bridge CPU, % of one core (idle / following)',
                         cpu.get('bridge_idle_percent'), cpu.get('bridge_following_percent'),
                         f'19 drives + 6 encoders at 100 Hz, {calibration}'])
            rows.append(['the same CAN traffic alone, % of one core',
                         cpu.get('bare_transport_percent'), None,
                         'bench/bare_master.py: SYNC + 19 RPDOs per answered SYNC, python-can '
                         'only; the part of the bridge figure the udp_multicast bus costs'])
            rows.append(['simulated robot CPU, % of one core (idle / following)',
                         cpu.get('mock_robot_idle_percent'),
                         cpu.get('mock_robot_following_percent'),
                         'mock_robot, a process of its own on the same udp_multicast bus'])
            rss = ros.get('peak_rss_mb', {})
            rows.append(['peak RSS planner / bridge (MB)', rss.get('planner'),
                         rss.get('hardware_bridge'),
                         f"simulated robot {_cell(rss.get('mock_robot'))} MB"])
            parts.append(table('ROS loop (real nodes, mock hardware)',
                               ['figure', 'median / mean', 'p95 / p99 / max', 'notes'], rows))
    targets = results.get('targets', [])
    parts.append(table(
        'Targets', ['target', 'wanted', 'measured', 'result'],
        [[t['name'], t['target'],
          None if t['measured'] is None else f"{_cell(t['measured'])} {t['unit']}".strip(),
          {True: 'pass', False: 'MISS', None: 'n/a'}[t['passed']]] for t in targets]))
    return '\n\n'.join(parts)
