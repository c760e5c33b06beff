"""
Configuration of the CAN side (no ROS): the robot's description plus the bus and timing.

The robot itself (sections, joint limits, cable geometry, node ids, scalings, travel and speed
limits) is a `robot_description.RobotDescription`, validated there by the one set of rules the
planner uses too; `DEFAULTS` lists the settings of the bus, the timing, the closed loop and the
mock, which only the bridge has. The ROS node declares one parameter per DEFAULTS entry (flat
names) and one `robot.<name>` per description entry. `BusConfig.from_dict` takes a plain dict
of both (flat names, as in tests and YAML files) and derives what the master and the mock need
(drive and encoder lists, cable model, scalings); `BusConfig.from_description` takes the
description and the bus settings apart.

Drive order (also the order of the drive lists below): the cable drives of section 1 (cables
k = 0, 1, 2 as in cable_model), then section 2, ..., then the feed drive. Cable drive node ids
default to 1..3n, the feed drive to 3n + 1 and the encoder modules (one per joint, base first) to
32 + i. COB-IDs follow the rule base + node id with the bases configurable (CiA 301 pre-defined
connection set by default).
"""

from dataclasses import dataclass, field
import math
from typing import Any, Dict, List, Mapping, Optional

import numpy as np

from snake_path_follower.core.kinematics import FEED_JOINT, joint_names
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.cable_model import (
    CableModel, DriveLimits, EncoderScaling, FeedScaling, ServoScaling)
# ConfigError (an invalid hardware value, with the parameter's name) is defined once, beside
# the robot description; the hardware and the bridge import it from here too.
from snake_path_follower.robot_description import (
    ConfigError, DescriptionError, ENTRIES as ROBOT_ENTRIES, RobotDescription)

# Former name of `joint_limits` (one value for all joints), still accepted by from_dict.
_RENAMED = {'joint_limit': 'joint_limits'}

# name: (default, description): the bridge's own settings (the robot is in ROBOT_ENTRIES).
DEFAULTS = {
    'interface': ('socketcan', 'python-can interface: socketcan on the robot, udp_multicast to '
                  'the simulated robot (mock_robot), virtual in-process'),
    'channel': ('can0', 'python-can channel (udp_multicast: the multicast group address)'),
    'udp_port': (43113, 'udp_multicast only: UDP port of the simulated bus'),
    'bitrate': (1000000, 'CAN bit rate (bit/s); used where the interface sets it'),
    'control_period': (0.01, 'SYNC and setpoint period (s); 0x60C2 of every drive is set to it'),
    'heartbeat_period': (0.05, 'producer heartbeat time written to 0x1017 of every node (s)'),
    'heartbeat_timeout': (0.08, 'a node whose heartbeat is older than this is stale (s)'),
    'encoder_sync_divider': (5, 'encoder modules send their TPDO every Nth SYNC'),
    'encoder_timeout': (0.08, 'an encoder whose TPDO is older than this is stale (s)'),
    'drive_timeout': (0.08, 'a drive whose TPDO is older than this is stale (s)'),
    'command_timeout': (0.5, 'no joint/feed command for this long: hold position (s)'),
    'step_period': (0.2, 'command period assumed until command stamps tell it (s)'),
    'auto_enable': (False, 'activate (at start with autostart) enables the drives, no ~/enable'),
    'sdo_timeout': (0.3, 'SDO response timeout during configuration (s)'),
    'drive_eds': ('', 'EDS file of the drives, checked at start ("": the simulated drive\'s)'),
    'encoder_eds': ('', 'EDS file of the encoder modules, checked at start ("": simulated)'),
    'closed_loop': (False, 'correct the joint targets from the joint encoders (integral loop)'),
    'closed_loop_gain': (2.0, 'closed loop: integral gain (1/s; time constant = 1/gain)'),
    'closed_loop_max_correction': (0.1, 'closed loop: bound of each pitch/yaw correction (rad)'),
    'closed_loop_delay': (0.03, 'closed loop: setpoint-to-encoder delay (drive lag + 1 SYNC, s)'),
    'mock_lag': (0.02, 'mock: time constant of a drive following its setpoint (s)'),
    'mock_speed_factor': (2.0, 'mock: drive speed limit as a multiple of the command limits'),
    'mock_cable_elasticity': (0.0, 'mock: fraction of every length change lost to stretch'),
}


@dataclass
class DriveConfig:
    """One CiA 402 drive: a cable drive (section, cable) or the feed drive."""

    name: str
    node_id: int
    kind: str  # 'cable' or 'feed'
    section: int = -1  # 0-based section of a cable drive
    cable: int = -1  # 0..2
    rpdo_cob_id: int = 0
    tpdo_cob_id: int = 0
    min_counts: int = ol.INT32_MIN
    max_counts: int = ol.INT32_MAX


@dataclass
class EncoderConfig:
    """One joint encoder module (pitch and yaw of one joint)."""

    name: str
    node_id: int
    joint: int  # 0-based
    tpdo_cob_id: int = 0


@dataclass
class BusConfig:
    """Validated configuration with everything derived from it."""

    values: dict
    drives: List[DriveConfig] = field(default_factory=list)
    encoders: List[EncoderConfig] = field(default_factory=list)

    def __getattr__(self, name):
        """Return a setting as an attribute (config.control_period)."""
        values = self.__dict__.get('values', {})
        if name in values:
            return values[name]
        raise AttributeError(name)

    @property
    def n_sections(self) -> int:
        return len(self.values['link_lengths'])

    @property
    def n_cables(self) -> int:
        return 3 * self.n_sections

    @property
    def joint_names(self) -> List[str]:
        """Names in the planner's order: joint_1_pitch, joint_1_yaw, joint_2_pitch, ..."""
        return joint_names(self.n_sections)

    @property
    def robot(self) -> RobotDescription:
        """Return the RobotDescription this configuration was built from."""
        return self.__dict__['description']

    @property
    def joint_limits(self) -> np.ndarray:
        return np.array(self.robot.joint_limits, dtype=float)

    # The hardware's objects built from the description: here, not on RobotDescription,
    # so that the description (below hardware in the layers) imports nothing of it.
    def cable_model(self) -> CableModel:
        r = self.robot
        return CableModel(r.n_sections, r.hole_radius, r.disk_offset, r.section_phase,
                          link_lengths=r.link_lengths)

    def servo_scalings(self) -> List[ServoScaling]:
        """One ServoScaling per cable drive (section by section, cable 0..2)."""
        r = self.robot
        return [ServoScaling(r.pulley_radius, r.gear_ratio, r.counts_per_rev,
                             direction=r.cable_directions[i],
                             zero_offset=r.cable_zero_offsets[i], pretension=r.pretension)
                for i in range(3 * r.n_sections)]

    def feed_scaling(self) -> FeedScaling:
        r = self.robot
        return FeedScaling(r.feed_counts_per_metre, r.feed_direction, r.feed_zero_offset)

    def encoder_scaling(self) -> EncoderScaling:
        """Return the EncoderScaling of every encoder channel (planner order)."""
        return EncoderScaling(self.encoder_counts_per_rad, self.encoder_directions,
                              self.encoder_zero_offsets)

    def drive_limits(self) -> DriveLimits:
        """Return the DriveLimits of all drives (counts), from cable_travel and feed_travel."""
        return DriveLimits([d.min_counts for d in self.drives],
                           [d.max_counts for d in self.drives])

    def bus_load(self) -> Dict[str, Any]:
        """
        Frames and worst-case bus load per control period of this layout.

        Per SYNC: the SYNC (0 bytes), one RPDO and one TPDO per drive (6 bytes each), the
        encoder TPDOs (8 bytes) every encoder_sync_divider-th SYNC, heartbeats (1 byte) of
        every node every heartbeat_period; bits with worst-case stuffing (object_layout).
        """
        drives, encoders = len(self.drives), len(self.encoders)
        per_cycle = {
            'sync': (1.0, ol.frame_bits(0)),
            'rpdo': (float(drives), ol.frame_bits(ol.DRIVE_RPDO.size)),
            'drive_tpdo': (float(drives), ol.frame_bits(ol.DRIVE_TPDO.size)),
            'encoder_tpdo': (encoders / int(self.encoder_sync_divider),
                             ol.frame_bits(ol.ENCODER_TPDO.size)),
            'heartbeat': ((drives + encoders) * self.control_period / self.heartbeat_period,
                          ol.frame_bits(1)),
        }
        frames = sum(count for count, _ in per_cycle.values())
        bits = sum(count * size for count, size in per_cycle.values())
        return {'frames_per_cycle': frames, 'bits_per_cycle': bits,
                'load': bits / (self.bitrate * self.control_period),
                'by_kind': per_cycle}

    @classmethod
    def from_dict(cls, given: Optional[Mapping[str, Any]] = None) -> 'BusConfig':
        """
        Validate `given` and derive drives and encoders; raise ConfigError if it cannot be used.

        given: flat names of DEFAULTS and of the robot description; missing keys take the
        defaults.
        """
        given = {_RENAMED.get(key, key): value for key, value in dict(given or {}).items()}
        unknown = sorted(set(given) - set(DEFAULTS) - set(ROBOT_ENTRIES))
        if unknown:
            raise ConfigError(f'unknown hardware setting(s): {", ".join(unknown)}')
        try:
            description = RobotDescription.from_values(
                {key: value for key, value in given.items() if key in ROBOT_ENTRIES})
        except DescriptionError as error:
            raise ConfigError(str(error)) from None
        return cls.from_description(
            description, {key: value for key, value in given.items() if key in DEFAULTS})

    @classmethod
    def from_description(cls, description: RobotDescription,
                         settings: Optional[Mapping[str, Any]] = None) -> 'BusConfig':
        """Validate the bus `settings` (DEFAULTS names) for `description`; derive the rest."""
        settings = dict(settings or {})
        unknown = sorted(set(settings) - set(DEFAULTS))
        if unknown:
            raise ConfigError(f'unknown hardware setting(s): {", ".join(unknown)}')
        values = {key: settings.get(key, default) for key, (default, _) in DEFAULTS.items()}
        for key, value in values.items():
            if isinstance(value, tuple):
                values[key] = list(value)
        # The robot's entries read as attributes too (config.link_lengths), as plain lists.
        values.update(description.to_dict())
        config = cls(values)
        config.__dict__['description'] = description
        config._validate()
        config._derive()
        return config

    def _positive(self, *names):
        for name in names:
            value = self.values[name]
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f'{name} must be a positive number, got {value!r}')

    def _validate(self):
        """Check the bus and timing rules (the robot's are RobotDescription's)."""
        v = self.values
        self._positive('bitrate', 'control_period', 'heartbeat_period', 'heartbeat_timeout',
                       'encoder_timeout', 'drive_timeout', 'command_timeout', 'step_period',
                       'sdo_timeout', 'mock_lag', 'mock_speed_factor')
        try:
            ol.interpolation_period(v['control_period'])
        except ValueError as error:
            raise ConfigError(f'control_period: {error}') from None
        if not 1 <= int(v['udp_port']) <= 65535:
            raise ConfigError('udp_port must be a UDP port, 1..65535')
        if int(v['encoder_sync_divider']) < 1 or int(v['encoder_sync_divider']) > 240:
            raise ConfigError('encoder_sync_divider must be 1..240 (CiA 301 transmission type)')
        if v['heartbeat_timeout'] <= v['heartbeat_period']:
            raise ConfigError('heartbeat_timeout must exceed heartbeat_period')
        if v['encoder_timeout'] <= v['control_period'] * int(v['encoder_sync_divider']):
            raise ConfigError('encoder_timeout must exceed the encoder period '
                              '(control_period * encoder_sync_divider)')
        if v['drive_timeout'] <= v['control_period']:
            raise ConfigError('drive_timeout must exceed control_period')
        if not isinstance(v['closed_loop'], bool):
            raise ConfigError(f'closed_loop must be true or false, got {v["closed_loop"]!r}')
        self._positive('closed_loop_gain', 'closed_loop_max_correction')
        encoder_period = v['control_period'] * int(v['encoder_sync_divider'])
        if v['closed_loop_gain'] * encoder_period > 0.5:
            raise ConfigError('closed_loop_gain * encoder period (control_period * '
                              'encoder_sync_divider) must be <= 0.5 (integral loop stability)')
        if v['closed_loop_max_correction'] > 0.5:
            raise ConfigError('closed_loop_max_correction must be <= 0.5 rad')
        delay = v['closed_loop_delay']
        if not (isinstance(delay, (int, float)) and math.isfinite(delay) and 0.0 <= delay <= 1.0):
            raise ConfigError(f'closed_loop_delay must be in [0, 1] s, got {delay!r}')
        for name in ('drive_eds', 'encoder_eds'):
            if not isinstance(v[name], str):
                raise ConfigError(f'{name} must be a file name (or empty), got {v[name]!r}')
        if not 0.0 <= v['mock_cable_elasticity'] < 0.5:
            raise ConfigError('mock_cable_elasticity must be in [0, 0.5)')

    def _derive(self):
        v = self.values
        n = self.n_sections
        self.drives = []
        scalings = self.servo_scalings()
        for i in range(n):
            for k in range(3):
                node = int(v['cable_node_ids'][3 * i + k])
                ends = scalings[3 * i + k].to_counts(np.asarray(v['cable_travel'], float))
                self.drives.append(DriveConfig(
                    f'cable_{i + 1}_{k}', node, 'cable', i, k,
                    v['rpdo_cob_base'] + node, v['tpdo_cob_base'] + node,
                    ol.clamp_int32(math.floor(min(ends))), ol.clamp_int32(math.ceil(max(ends)))))
        feed = int(v['feed_node_id'])
        ends = self.feed_scaling().to_counts(np.asarray(v['feed_travel'], float))
        self.drives.append(DriveConfig(
            FEED_JOINT, feed, 'feed', rpdo_cob_id=v['rpdo_cob_base'] + feed,  # joint's name
            tpdo_cob_id=v['tpdo_cob_base'] + feed,
            min_counts=ol.clamp_int32(math.floor(min(ends))),
            max_counts=ol.clamp_int32(math.ceil(max(ends)))))
        self.encoders = [
            EncoderConfig(f'joint_{j + 1}', int(node), j, v['tpdo_cob_base'] + int(node))
            for j, node in enumerate(v['encoder_node_ids'])]
        cob_ids = [d.rpdo_cob_id for d in self.drives] + [d.tpdo_cob_id for d in self.drives]
        cob_ids += [e.tpdo_cob_id for e in self.encoders]
        if len(set(cob_ids)) != len(cob_ids) or any(not 0x80 < c <= 0x7FF for c in cob_ids):
            raise ConfigError('PDO COB-IDs must be distinct 11-bit ids above 0x80')
