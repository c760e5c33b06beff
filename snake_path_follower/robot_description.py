"""
The robot description: one typed, validated record of the snake that every part is built from.

What the planner, the hardware bridge, the simulated robot and the demo must agree on lives
here and nowhere else: the sections (link lengths), the per-joint cone limits, the feed stroke,
the cable geometry, the drive and encoder node ids, the servo, feed and encoder scaling, and the
travel and speed limits. `RobotDescription.from_values` checks a plain dict (from ROS
parameters or a YAML file) by one set of rules; everything else is derived from the result:
`snake_model()` (the core's SnakeModel), `cable_model()`, `servo_scalings()`,
`feed_scaling()`, and `hardware.bus_config.BusConfig` (drives, encoders, COB-IDs).

In the YAML it is the `robot:` block of the `/**:` section, which every node reads; as ROS
parameters its entries are `robot.<name>`. The bridge publishes the description it runs with
(`to_json`) on the latched topic `robot_description`; the planner compares it with its own
(`differences`) before it commands anything.

No ROS imports (numpy and the core only).
"""

from collections.abc import Sequence
from dataclasses import dataclass, fields
import hashlib
import json
import math

import numpy as np

from snake_path_follower.core import SnakeModel

DEFAULT_SECTIONS = 6
MAX_SECTIONS = 64
# CiA 301 pre-defined connection set: RPDO1 = 0x200 + node id, TPDO1 = 0x180 + node id.
RPDO1_BASE = 0x200
TPDO1_BASE = 0x180
# The prefix of the ROS parameters (the `robot:` block of the YAML).
PARAMETER_PREFIX = 'robot.'
# Floats that differ by less than this (relative) are the same value (YAML round trips).
SAME_VALUE = 1e-9


class DescriptionError(ValueError):
    """A robot description that cannot be used; the message names the entry and says why."""


class ConfigError(ValueError):
    """A configuration (planner or hardware) that cannot be used; the message says why."""


def body_length(link_lengths: Sequence[float]) -> float:
    """Return the length of the body (m): the sum of the link lengths."""
    return float(sum(float(v) for v in link_lengths))


def effective_stroke(link_lengths: Sequence[float], feed_stroke: float) -> float:
    """Return the feed stroke in m: `feed_stroke`, where 0 means the body length."""
    return float(feed_stroke) if feed_stroke > 0.0 else body_length(link_lengths)


def _field(default, description, kind, per=None):
    """Metadata of one entry: default, description, kind (float/int/floats/ints), per."""
    return {'default': default, 'description': description, 'kind': kind, 'per': per}


_N = DEFAULT_SECTIONS
# name -> (default, description, kind, per): `per` = how many values a list holds ('joint':
# n, 'cable': 3 n, 'channel': 2 n, 2: a [min, max] pair); a list of one value means all.
ENTRIES = {
    'link_lengths': _field([0.185] * _N, 'joint-to-joint length of every section from the '
                           'base (m); their number is the number of sections', 'floats'),
    'joint_limits': _field([math.radians(30.0)], 'cone half-angle limit of the bending '
                           'angle of every joint from the base (rad; one value = all joints)',
                           'floats', 'joint'),
    'feed_stroke': _field(0.0, 'travel of the feed base used by the planner (m); 0 = the '
                          'total body length', 'float'),
    'hole_radius': _field(0.012, 'radius of the cable holes (m)', 'float'),
    'disk_offset': _field(0.008, 'distance of the disk faces from each joint centre (m)',
                          'float'),
    'section_phase': _field([i * 2.0 * math.pi / 3.0 / _N for i in range(_N)],
                            'angle of cable 0 of every section about the link x axis (rad)',
                            'floats', 'joint'),
    'cable_node_ids': _field(list(range(1, 3 * _N + 1)),
                             'CANopen node ids of the cable drives (3 per section)', 'ints',
                             'cable'),
    'feed_node_id': _field(3 * _N + 1, 'CANopen node id of the feed drive', 'int'),
    'encoder_node_ids': _field(list(range(33, 33 + _N)),
                               'CANopen node ids of the joint encoder modules', 'ints', 'joint'),
    'rpdo_cob_base': _field(RPDO1_BASE, 'RPDO1 COB-ID = this + node id (512 = 0x200)', 'int'),
    'tpdo_cob_base': _field(TPDO1_BASE, 'TPDO1 COB-ID = this + node id (384 = 0x180)', 'int'),
    'pulley_radius': _field(0.01, 'cable pulley radius (m)', 'float'),
    'gear_ratio': _field(10.0, 'motor turns per pulley turn', 'float'),
    'counts_per_rev': _field(4096, 'drive position counts per motor turn', 'int'),
    'cable_directions': _field([1], 'counting direction of every cable drive (+1/-1; one '
                               'for all)', 'ints', 'cable'),
    'cable_zero_offsets': _field([0.0], 'counts of every cable drive at the straight pose '
                                 '(one for all)', 'floats', 'cable'),
    'pretension': _field(0.0005, 'cable taken up beyond the straight length (m)', 'float'),
    'cable_travel': _field([-0.04, 0.04], 'allowed cable length change [min, max] (m)',
                           'floats', 2),
    'max_cable_speed': _field(0.03, 'cable speed limit (m/s)', 'float'),
    'feed_counts_per_metre': _field(1.0e6, 'feed drive counts per metre', 'float'),
    'feed_direction': _field(1, 'counting direction of the feed drive (+1/-1)', 'int'),
    'feed_zero_offset': _field(0.0, 'feed drive counts at feed position 0', 'float'),
    'feed_travel': _field([-0.01, 1.2], 'allowed feed position [min, max] (m)', 'floats', 2),
    'max_feed_speed': _field(0.15, 'feed speed limit (m/s)', 'float'),
    'encoder_counts_per_rad': _field(2.0 ** 14 / (2.0 * math.pi), 'encoder counts per radian',
                                     'float'),
    'encoder_directions': _field([1], 'direction of every encoder channel, pitch/yaw per '
                                 'joint (one for all)', 'ints', 'channel'),
    'encoder_zero_offsets': _field([0.0], 'encoder counts at angle 0, pitch/yaw per joint '
                                   '(one for all)', 'floats', 'channel'),
}
# The entries the path planning itself depends on (the rest is the drive train).
PLANNING_ENTRIES = ('link_lengths', 'joint_limits', 'feed_stroke')


def defaults():
    """Return the default values (the paper's hardware), as a plain dict."""
    return {name: (list(entry['default']) if isinstance(entry['default'], list)
                   else entry['default']) for name, entry in ENTRIES.items()}


def _number(name, value, integer):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise DescriptionError(f'{name} must be a number, got {value!r}')
    if integer:
        if float(value) != int(value):
            raise DescriptionError(f'{name} must be an integer, got {value!r}')
        return int(value)
    value = float(value)
    if not math.isfinite(value):
        raise DescriptionError(f'{name} must be finite, got {value!r}')
    return value


def _convert(name, value, kind):
    """Return `value` as the entry's type (float, int, tuple of them) or raise."""
    if kind in ('float', 'int'):
        if isinstance(value, (list, tuple, np.ndarray)):
            raise DescriptionError(f'{name} must be one number, got {list(value)!r}')
        return _number(name, value, kind == 'int')
    if isinstance(value, (str, bytes)) or not hasattr(value, '__iter__'):
        value = [value]
    return tuple(_number(name, v, kind == 'ints') for v in value)


@dataclass(frozen=True)
class RobotDescription:
    """The validated description (SI units: m, rad, s; counts). Build with from_values."""

    link_lengths: tuple
    joint_limits: tuple
    feed_stroke: float
    hole_radius: float
    disk_offset: float
    section_phase: tuple
    cable_node_ids: tuple
    feed_node_id: int
    encoder_node_ids: tuple
    rpdo_cob_base: int
    tpdo_cob_base: int
    pulley_radius: float
    gear_ratio: float
    counts_per_rev: int
    cable_directions: tuple
    cable_zero_offsets: tuple
    pretension: float
    cable_travel: tuple
    max_cable_speed: float
    feed_counts_per_metre: float
    feed_direction: int
    feed_zero_offset: float
    feed_travel: tuple
    max_feed_speed: float
    encoder_counts_per_rad: float
    encoder_directions: tuple
    encoder_zero_offsets: tuple

    # ------------------------------------------------------------------ building

    @classmethod
    def from_values(cls, given=None):
        """
        Validate `given` (name -> value; missing names take the defaults) and return it.

        Lists of one value are spread over every joint / cable / encoder channel. Raises
        DescriptionError naming the first unusable entry (unknown names included).
        """
        given = dict(given or {})
        unknown = sorted(set(given) - set(ENTRIES))
        if unknown:
            raise DescriptionError(f'unknown robot description entries: {", ".join(unknown)}')
        values = defaults()
        values.update(given)
        converted = {name: _convert(name, values[name], entry['kind'])
                     for name, entry in ENTRIES.items()}
        lengths = converted['link_lengths']
        n = len(lengths)
        # The sections first: every count below depends on them.
        found = [problem for problem in planning_problems(lengths, [0.5], 0.0)
                 if problem.startswith('link_lengths')]
        if found:
            raise DescriptionError(found[0])
        counts = {'joint': n, 'cable': 3 * n, 'channel': 2 * n, 2: 2}
        for name, entry in ENTRIES.items():
            per = entry['per']
            if per is None:
                continue
            value = converted[name]
            wanted = counts[per]
            if len(value) == 1 and per != 2 and not name.endswith('node_ids'):
                value = value * wanted
            if len(value) != wanted:
                what = {'joint': 'one per joint', 'cable': '3 per section',
                        'channel': 'pitch and yaw per joint', 2: '[min, max]'}[per]
                one = '' if per == 2 or name.endswith('node_ids') else '1 or '
                raise DescriptionError(f'{name} needs {one}{wanted} values ({what}), '
                                       f'got {len(value)}')
            converted[name] = value
        description = cls(**converted)
        description._validate()
        return description

    @classmethod
    def from_json(cls, text):
        """Parse and validate a description published by `to_json`."""
        try:
            values = json.loads(text)
        except (TypeError, ValueError) as error:
            raise DescriptionError(f'not a robot description (JSON): {error}') from None
        if not isinstance(values, dict):
            raise DescriptionError('not a robot description: expected a JSON object')
        return cls.from_values(values)

    # ------------------------------------------------------------------ the rules

    def _validate(self):
        """Check the one set of rules (raises DescriptionError with the entry's name)."""
        found = planning_problems(self.link_lengths, self.joint_limits, self.feed_stroke)
        if found:
            raise DescriptionError('; '.join(found))
        for name in ('hole_radius', 'disk_offset', 'pulley_radius', 'gear_ratio',
                     'counts_per_rev', 'feed_counts_per_metre', 'max_cable_speed',
                     'max_feed_speed', 'encoder_counts_per_rad'):
            if not getattr(self, name) > 0:
                raise DescriptionError(f'{name} must be positive, got {getattr(self, name)}')
        if self.pretension < 0.0:
            raise DescriptionError(f'pretension must be >= 0 m, got {self.pretension}')
        if any(v < 2.0 * self.disk_offset for v in self.link_lengths):
            raise DescriptionError('link_lengths: every link must be at least as long as its '
                                   f'two disk offsets ({2 * self.disk_offset} m)')
        for name in ('cable_directions', 'encoder_directions'):
            if any(d not in (1, -1) for d in getattr(self, name)):
                raise DescriptionError(f'{name} must each be +1 or -1')
        if self.feed_direction not in (1, -1):
            raise DescriptionError('feed_direction must be +1 or -1')
        for name in ('cable_travel', 'feed_travel'):
            low, high = getattr(self, name)
            if not low < high:
                raise DescriptionError(f'{name} must be [min, max] with min < max')
        low, high = self.cable_travel
        if not low < 0.0 < high:
            raise DescriptionError('cable_travel must hold 0 (the straight pose)')
        low, high = self.feed_travel
        if not (low <= 0.0 and self.stroke <= high + 1e-12):
            raise DescriptionError(
                f"feed_travel {list(self.feed_travel)} m must hold the planner's feed range "
                f'[0, {self.stroke:.4g}] m (feed_stroke, 0 = the body length)')
        ids = list(self.cable_node_ids) + [self.feed_node_id] + list(self.encoder_node_ids)
        if len(set(ids)) != len(ids) or any(not 1 <= i <= 127 for i in ids):
            raise DescriptionError('node ids (cable_node_ids, feed_node_id, '
                                   'encoder_node_ids) must be distinct and within 1..127')
        cob_ids = ([self.rpdo_cob_base + i for i in ids[:-len(self.encoder_node_ids)]]
                   + [self.tpdo_cob_base + i for i in ids])
        if len(set(cob_ids)) != len(cob_ids) or any(not 0x80 < c <= 0x7FF for c in cob_ids):
            raise DescriptionError('rpdo_cob_base, tpdo_cob_base: PDO COB-IDs must be '
                                   'distinct 11-bit ids above 0x80')

    # ------------------------------------------------------------------ derived

    @property
    def n_sections(self):
        return len(self.link_lengths)

    @property
    def total_length(self):
        return body_length(self.link_lengths)

    @property
    def stroke(self):
        """Return the feed stroke in m (0 in the entry means the total body length)."""
        return effective_stroke(self.link_lengths, self.feed_stroke)

    def snake_model(self):
        """Return the core's model: link lengths, per-joint limits, feed stroke."""
        return SnakeModel(np.array(self.link_lengths), np.array(self.joint_limits),
                          feed_stroke=self.stroke)

    # ------------------------------------------------------------------ exchange

    def to_dict(self):
        """Plain values (lists for the tuples), what `from_values` takes back."""
        return {f.name: (list(getattr(self, f.name)) if isinstance(getattr(self, f.name), tuple)
                         else getattr(self, f.name)) for f in fields(self)}

    def to_json(self):
        """Return the description as JSON text (sorted keys; floats round-trip exactly)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    def fingerprint(self):
        """Return a short hash of the description (what a journal is bound to)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    def differences(self, other):
        """Names of the entries in which `other` differs, each with both values."""
        found = []
        for f in fields(self):
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if not _same(mine, theirs):
                found.append((f.name, mine, theirs))
        return found


def planning_problems(link_lengths, joint_limits, feed_stroke):
    """
    Check the entries the planning depends on; return every reason they cannot be used.

    The planner's configuration checks its copy by these very rules (planner_session).
    """
    found = []
    lengths = [float(v) for v in link_lengths]
    n = len(lengths)
    if not 1 <= n <= MAX_SECTIONS:
        found.append(f'link_lengths needs 1..{MAX_SECTIONS} sections, got {n}')
    elif not all(math.isfinite(v) and 1e-3 <= v <= 10.0 for v in lengths):
        found.append(f'link_lengths must each be 0.001..10 m, got {lengths}')
    limits = [float(v) for v in np.atleast_1d(joint_limits)]
    # A universal joint's yaw is undefined at a pitch of pi/2: the cone stays inside it.
    if len(limits) not in (1, n):
        found.append(f'joint_limits needs 1 or {n} values (one per joint), got {len(limits)}')
    elif not all(math.isfinite(v) and 1e-3 <= v < math.pi / 2 for v in limits):
        found.append(f'joint_limits must each be in [0.001, pi/2) rad, got {limits}')
    total = body_length(lengths)
    if not (math.isfinite(feed_stroke) and 0.0 <= feed_stroke <= total + 1e-12):
        found.append(f'feed_stroke must be 0 (= body length) or up to the body length '
                     f'({total:.4g} m), got {feed_stroke}')
    return found


def _same(a, b):
    if isinstance(a, tuple) or isinstance(b, tuple):
        return (isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b)
                and all(_same(x, y) for x, y in zip(a, b)))
    return math.isclose(float(a), float(b), rel_tol=SAME_VALUE, abs_tol=1e-12)


def describe_differences(differences, mine='planner', theirs='bridge'):
    """One line naming every differing entry with both values."""
    return '; '.join(f'{name} ({mine} {_show(a)}, {theirs} {_show(b)})'
                     for name, a, b in differences)


def _show(value):
    if isinstance(value, tuple):
        return '[' + ', '.join(f'{v:.6g}' for v in value) + ']'
    return f'{value:.6g}'


def params_file_values(paths, node_name):
    """
    Return the parameters a node named `node_name` gets from ROS params files.

    Later files win.

    The `/**` section and the node's own section of every file, nested names joined by
    dots (`robot.link_lengths`), as `--params-file` gives them to the node.
    """
    import yaml
    values = {}
    for path in paths:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream) or {}
        for section in ('/**', node_name, '/' + node_name):
            parameters = (document.get(section) or {}).get('ros__parameters') or {}
            values.update(_flatten(parameters))
    return values


def _flatten(parameters, prefix=''):
    flat = {}
    for name, value in parameters.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{prefix}{name}.'))
        else:
            flat[prefix + name] = value
    return flat


def from_params_files(paths, node_name):
    """Return the RobotDescription that a node gets from these params files."""
    values = params_file_values(paths, node_name)
    return RobotDescription.from_values({
        name[len(PARAMETER_PREFIX):]: value for name, value in values.items()
        if name.startswith(PARAMETER_PREFIX)})
