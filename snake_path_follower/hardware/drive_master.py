"""
CANopen master of the snake: CiA 402 drives in CSP and joint encoder modules (no ROS).

Threads and who owns what:
- the control thread (this module) is the only one that sends on the bus once the master runs:
  once per SYNC (woken by the drives' TPDOs that answer it) it sends one RPDO (controlword +
  target position) to every drive;
- the SYNC comes from python-can's periodic send (kernel-timed on SocketCAN), never from a
  Python loop; where python-can's own thread sends it, its send errors come to `_on_sync_error`
  (counted, the task keeps trying every period) instead of ending the task;
- canopen's Notifier thread only receives: TPDOs, heartbeats and EMCYs are decoded and handed
  over under `self._lock`; nothing there sends or blocks;
- the configurer thread sends only to a node that booted after it was configured (its SDO
  configuration again, then NMT start for that node while active); canopen's send lock orders
  its frames with the control thread's. While inactive (no control thread) it also judges the
  nodes' health every heartbeat period; it sends nothing for that;
- the caller's thread sends only in the life-cycle calls below, never while the control
  thread runs (deactivate stops it before it sends SHUTDOWN).

Life cycle (the bridge's lifecycle transitions map onto it one to one):
- `configure`: open the bus, NMT pre-operational (broadcast), per node SDO configuration
  (heartbeat time, PDO mapping and transmission types, CSP mode, 0x60C2 = SYNC period, quick
  stop option, software position limits). Nothing cyclic is sent: no SYNC, no RPDO.
- `activate`: NMT start (broadcast), SYNC, control thread. The drives' goal stays disabled
  until `enable`.
- `deactivate`: control thread and SYNC stop, every drive gets SHUTDOWN (power stage off) at
  the target it holds, applied by one last SYNC; back to configured.
- `close`: deactivate if active, disconnect (closing the bus the master opened).
- `start` = configure + activate; `stop` sends SHUTDOWN from any configured state (also
  inactive: belt and braces), then closes.
A boot-up message from a node after configure (powered up late, power cycled, reset: its object
dictionary is back at the EDS defaults) makes it stale until it is configured (and, while
active, started) again. The drive state machine is walked by PDO, all drives at once
(`cia402.drive_command`), never by the blocking BaseNode402 setters.

Safety: motion (setpoints from the SetpointGenerator) only while the goal is 'enabled', every
drive reports OPERATION ENABLED and every node is healthy (heartbeat, TPDO fresh, no fault);
otherwise every enabled drive holds its last target and every other drive's target follows
its actual position within the speed limit (so that enabling never jumps). A CAN send error
(`can.CanError`) is counted and the frame retried; SYNC or RPDO sends failing for two periods
are a bus fault (ERROR, hold) until they succeed again; the node never crashes on them.

Staleness is judged on the bus's own time: every frame carries its receive timestamp (the
kernel's on SocketCAN), and a node's heartbeat is lost when the newest frame received from
anyone is more than the timeout younger than the node's last one. TPDOs answer SYNCs, so they
are judged in SYNCs: a node's TPDO is missing when the pacing drive has answered more SYNCs
since than the timeout holds periods (a SYNC sender that falls behind delays all answers
alike and trips nothing). A receive thread that a loaded machine
holds back delays every frame alike and trips nothing; a real silence of one node among the
others shows at the timeout. Silence of the whole bus shows once the master's clock is
`BUS_SILENCE` past the newest frame. The socket gets a receive buffer for a second of frames
(`can_bus.RECEIVE_BUFFER`), so frames wait for a late receive thread instead of being dropped.

Events (enable, disable, quick stop, drives enabled, hold begins and ends and why, node lost and
back, fault and clear, bus faults, shutdown) are logged once each, at INFO for operation and
WARNING/ERROR for faults; a fault that lasts is repeated at most every `REPEAT_LOG` seconds.
"""

from dataclasses import dataclass, field
import logging
import struct
import sys
import threading
import time
from typing import Optional

import can
import canopen
import numpy as np

from snake_path_follower.core.kinematics import bending_of
from snake_path_follower.hardware import cia402, object_layout as ol
from snake_path_follower.hardware.can_bus import (
    enlarge_receive_buffer, master_filters, open_bus)

LOG = logging.getLogger(__name__)

OK, WARN, ERROR = 0, 1, 2
IDLE = 'idle: no command, holding'  # the normal state between command streams (not a fault)
BUS_SILENCE = 0.5  # s without any frame at all (by the master's clock): every node is stale
REPEAT_LOG = 10.0  # s between log lines of a fault that lasts
FAILING_CYCLES = 2  # control periods of failing SYNC/RPDO sends that make a bus fault
# s a motion start may wait for the drives to reach the targets they hold; longer is a fault
# (a jammed drive, or one whose position loop does not follow without faulting itself)
SETTLE_TIMEOUT = 2.0


class _QuietCyclicSendErrors(logging.Filter):
    """Drop python-can's traceback of a failed periodic send the master counts itself."""

    def filter(self, record):  # noqa: A003 - logging.Filter's own method name
        return not (record.exc_info and isinstance(record.exc_info[1], can.CanError)
                    or isinstance(record.msg, can.CanError))


def _quiet_cyclic_send_errors():
    """Install the filter on python-can's periodic-send logger (once per process)."""
    logger = logging.getLogger('can.bcm')
    if not any(isinstance(f, _QuietCyclicSendErrors) for f in logger.filters):
        logger.addFilter(_QuietCyclicSendErrors())


@dataclass
class NodeStatus:
    """What the master knows of one node (drive or encoder)."""

    name: str
    node_id: int
    kind: str
    configured: bool = False
    config_error: str = ''
    boots: int = 0  # boot-up messages seen: each one undoes the SDO configuration
    statusword: Optional[int] = None
    position: Optional[int] = None
    previous_position: Optional[int] = None
    pdo_time: Optional[float] = None
    pdo_answer: Optional[int] = None  # SYNCs answered by the pacing drive at its last TPDO
    previous_pdo_time: Optional[float] = None
    heartbeat_time: Optional[float] = None
    nmt_state: Optional[int] = None
    emcy_code: int = 0
    emcy_time: Optional[float] = None
    pitch: Optional[int] = None
    yaw: Optional[int] = None
    previous_pitch: Optional[int] = None
    previous_yaw: Optional[int] = None
    health: str = 'stale'
    level: int = ERROR
    message: str = 'no data yet'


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
    setpoints: dict = field(default_factory=dict)
    bus_faults: list = field(default_factory=list)  # 'SYNC send failing: ...', ...
    sync_errors: int = 0
    rpdo_errors: int = 0
    largest_receive_delay: float = 0.0  # s, frame receive time to its processing
    largest_frame_gap: float = 0.0  # s, between a node's consecutive heartbeats (bus time)
    settle_fault: str = ''  # drives that did not reach their held targets in SETTLE_TIMEOUT


class DriveMaster:
    """Owns a canopen.Network on a python-can bus; runs SYNC, the state machine and setpoints."""

    def __init__(self, config, generator, bus=None, logger=None, clock=time.monotonic,
                 sync_producer=True, bus_factory=None):
        """
        Use `bus` if given (e.g. a virtual bus), else open one at every configure().

        The bus is opened from the config, or by `bus_factory()` where given (a traced bus);
        an opened bus is the master's: close() shuts it down. A given `bus` is the caller's.

        `clock` (monotonic seconds) times everything the master decides by: frame arrivals,
        timeouts, setpoint samples. `sync_producer` False leaves the SYNC to someone else on
        the bus (another master, or a test that steps simulated time SYNC by SYNC with its own
        clock): the control cycle is paced by the drives' answers either way.
        """
        self.config = config
        self._clock = clock
        self._sync_producer = sync_producer
        self.generator = generator
        self.log = logger or LOG
        self._bus = bus
        self._own_bus = bus is None
        self._bus_factory = bus_factory
        self.network = None
        self._lock = threading.Lock()  # state handed over by the Notifier thread
        self._control_lock = threading.Lock()  # one control cycle / zeroing at a time
        self._stop = threading.Event()  # the control thread ends (deactivate)
        self._closing = threading.Event()  # the configurer thread ends (close)
        # Control cycle pacing: the pacing drive's TPDO answers a SYNC (see _run).
        self._answers = threading.Condition()
        self._answered = 0
        self._pacing = int(np.argmax([d.tpdo_cob_id for d in config.drives]))
        self._thread = None
        self._goal = ol.GOAL_DISABLED
        self._fault_reset_armed = False
        self._motion_was_allowed = False
        self._reset_correction = True  # closed loop: drop the correction at the next start
        self._hold_reason = 'starting'
        self._controlwords = [ol.CW_DISABLE_VOLTAGE] * len(config.drives)
        self._targets = [None] * len(config.drives)
        # Largest target change per control period of every drive (counts): the speed limits.
        scalings = generator.scalings
        self.max_target_step = np.array(
            [abs(s.counts_per_metre) * config.max_cable_speed * config.control_period
             for s in scalings] + [abs(generator.feed_scaling.counts_per_metre)
                                   * config.max_feed_speed * config.control_period])
        self._ramp_step = np.maximum(np.floor(self.max_target_step), 1.0)
        self._send_errors = 0
        self._last_send_error = ''
        self._started_at = None
        self._sync_running = False
        self._sync_task = None
        self._sync_errors = 0
        self._sync_error_time = None
        self._rpdo_errors = 0
        self._rpdo_failing = 0  # consecutive cycles with an RPDO that could not be sent
        self._bus_faults = []
        self._logged = {}  # event key -> time it was last logged (faults that last)
        self._last_hold_reason = None
        self._last_goal = None
        # Frame times: the bus's receive timestamps where the master runs on the real clock
        # (see the module docstring); a test's simulated clock times frames as they are seen.
        self._bus_time = clock is time.monotonic
        self._newest_frame = None
        self._newest_seen = None
        self.largest_receive_delay = 0.0
        self.largest_frame_gap = 0.0
        self._health_callbacks = []
        self._encoder_scaling = config.encoder_scaling()  # zero() moves its zero
        self.drives = [NodeStatus(d.name, d.node_id, 'drive') for d in config.drives]
        self.encoders = [NodeStatus(e.name, e.node_id, 'encoder') for e in config.encoders]
        self.cycles = 0
        self.late_cycles = 0
        self._sample_time = None
        self._last_cycle = None
        self._settling_since = None
        self._settle_fault = ''
        # A node that boots after it was configured (powered up late, power cycled, reset)
        # is configured again by a thread of its own: SDO transfers block for round trips.
        self._configurers = {}  # node id -> configure(node)
        self._reconfigure = threading.Event()
        self._configurer_thread = None

    # --- life cycle ----------------------------------------------------------------------
    # configure() -> activate() -> deactivate() -> activate() ... -> close(); configure()
    # again after close(). start() is configure() + activate(), stop() disables the drives
    # from any of these states and closes.
    @property
    def configured(self):
        """Say whether the bus is open and the nodes are configured: from configure on."""
        return self.network is not None

    @property
    def active(self):
        """Say whether SYNC and the control cycle run (activate() until deactivate())."""
        return self._thread is not None

    def configure(self):
        """
        Open the bus and configure every node by SDO; nothing cyclic is sent yet.

        NMT pre-operational (broadcast), then each node's SDO configuration. A node that does
        not answer stays unconfigured (reported) until it boots. Also after close().
        """
        if self.configured:
            return
        c = self.config
        # Python hands the GIL over every 5 ms by default; with a dozen busy threads (rclpy
        # executors, bus notifiers) a waking control thread could wait 100+ ms for it. 1 ms
        # keeps the control period and the frame timestamps honest (process-wide setting).
        if sys.getswitchinterval() > 0.001:
            sys.setswitchinterval(0.001)
        self._reset_session()
        if self._bus is None:
            self._bus = (self._bus_factory() if self._bus_factory is not None else
                         open_bus(c.interface, c.channel, c.bitrate, c.udp_port))
        self._bus.set_filters(master_filters(c))
        enlarge_receive_buffer(self._bus)  # also a bus passed in (a trace, a test's)
        self.network = canopen.Network(self._bus)
        self.network.NOTIFIER_CYCLE = 0.1  # receive timeout: bounds the time stop() takes
        for drive in c.drives:
            node = canopen.RemoteNode(drive.node_id, ol.drive_dictionary(drive.node_id))
            node.sdo.RESPONSE_TIMEOUT = c.sdo_timeout
            self.network.add_node(node)
        for encoder in c.encoders:
            node = canopen.RemoteNode(
                encoder.node_id, ol.encoder_dictionary(encoder.node_id, c.encoder_sync_divider))
            node.sdo.RESPONSE_TIMEOUT = c.sdo_timeout
            self.network.add_node(node)
        self.network.connect()
        for i, drive in enumerate(c.drives):
            self._subscribe(drive.node_id, drive.tpdo_cob_id, self.drives[i], self._on_drive_tpdo)
        for i, encoder in enumerate(c.encoders):
            self._subscribe(encoder.node_id, encoder.tpdo_cob_id, self.encoders[i],
                            self._on_encoder_tpdo)
        self._send_retrying(ol.NMT_COB_ID, bytes([ol.NMT_PRE_OPERATIONAL, 0]))
        for drive in c.drives:
            self._configurers[drive.node_id] = (
                lambda node, d=drive: self._configure_drive(node, d))
        for encoder in c.encoders:
            self._configurers[encoder.node_id] = (
                lambda node, e=encoder: self._configure_encoder(node, e))
        for status in self.drives + self.encoders:
            self._configure(status)
        self._started_at = self._clock()
        self._closing.clear()
        self._configurer_thread = threading.Thread(
            target=self._reconfigure_booted, name='drive_master_configurer', daemon=True)
        self._configurer_thread.start()

    def activate(self):
        """Start every node (NMT start), the SYNC and the control thread; drives stay as set."""
        if self.active:
            return
        if not self.configured:
            raise RuntimeError('activate: not configured (call configure first)')
        with self._control_lock:
            self._last_cycle = None  # the time inactive is no late cycle
            self._sample_time = None
            self._motion_was_allowed = False
            self._hold_reason = 'starting'
        self._send_retrying(ol.NMT_COB_ID, bytes([ol.NMT_START, 0]))
        self._started_at = self._clock()
        if self._sync_producer:
            self._start_sync()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='drive_master', daemon=True)
        self._thread.start()

    def deactivate(self):
        """Hold every drive's target and disable it (SHUTDOWN); stop SYNC and control cycle."""
        if self.active:
            self._halt()
            self.log.info('deactivate: every drive sent SHUTDOWN (power stage off) at its held '
                          'target; SYNC and the control cycle stopped')

    def close(self):
        """Deactivate if active, then disconnect (and close the bus if the master opened it)."""
        self.deactivate()
        if self._configurer_thread is not None:
            self._closing.set()
            self._reconfigure.set()
            self._configurer_thread.join(timeout=2.0)
            self._configurer_thread = None
        if self.network is not None:
            if self._own_bus:
                self.network.disconnect()  # shuts the bus down
                self._bus = None  # a later configure() opens a new one
            elif self.network.notifier is not None:
                self.network.notifier.stop(1.0)
            self.network = None

    def start(self):
        """Configure every node, start them, start SYNC and the control thread."""
        self.configure()
        self.activate()

    def stop(self):
        """Disable the drives (SHUTDOWN, also when inactive), stop SYNC and control, close."""
        if self.configured:
            self._halt()
            self.log.info('shutdown: every drive sent SHUTDOWN (power stage off); SYNC and '
                          'the control cycle stopped')
        self.close()

    def _halt(self):
        """
        Stop the control thread and the SYNC, then send every drive SHUTDOWN at its target.

        The RPDOs are synchronous: a drive acts on one at the next SYNC. As SYNC producer the
        master sends that one SYNC itself, after the periodic SYNC has stopped; otherwise the
        SYNC producer's next SYNC applies it.
        """
        if self._thread is not None:
            with self._lock:
                self._goal = ol.GOAL_DISABLED
                self._fault_reset_armed = False
            self._stop.set()
            with self._answers:
                self._answers.notify_all()
            self._thread.join(timeout=2.0)
            self._thread = None
            self._reconfigure.set()  # the configurer thread watches health from now on
        self.generator.hold()
        if self._sync_task is not None:
            try:
                self._sync_task.stop()
            except Exception:  # noqa: B902 - a stopped task may raise on stop; stopping
                pass
            self._sync_task = None
        self._sync_running = False
        for i, drive in enumerate(self.config.drives):
            target = self._targets[i] if self._targets[i] is not None else 0
            self._controlwords[i] = ol.CW_SHUTDOWN
            try:
                self.network.send_message(drive.rpdo_cob_id,
                                          ol.DRIVE_RPDO.pack(ol.CW_SHUTDOWN, target))
            except (can.CanError, RuntimeError):
                pass
        if self._sync_producer:
            self._send_retrying(ol.SYNC_COB_ID, b'', attempts=2)
        with self._lock:
            self._motion_was_allowed = False
            self._hold_reason = 'inactive: drives disabled, nothing sent'

    def _reset_session(self):
        """Forget what the last configure() .. close() learnt of the nodes (a fresh bus)."""
        c = self.config
        with self._lock:
            self.drives = [NodeStatus(d.name, d.node_id, 'drive') for d in c.drives]
            self.encoders = [NodeStatus(e.name, e.node_id, 'encoder') for e in c.encoders]
            self._goal = ol.GOAL_DISABLED
            self._fault_reset_armed = False
            self._motion_was_allowed = False
            self._reset_correction = True
            self._hold_reason = 'inactive: configured, nothing sent'
            self._controlwords = [ol.CW_DISABLE_VOLTAGE] * len(c.drives)
            self._targets = [None] * len(c.drives)
            self._newest_frame = self._newest_seen = None
            self._bus_faults = []
            self._sync_error_time = None
            self._rpdo_failing = 0
        with self._answers:
            self._answered = 0
        self._pacing = int(np.argmax([d.tpdo_cob_id for d in c.drives]))
        self._logged = {}
        self._last_hold_reason = None
        self._last_goal = None
        self._last_cycle = None
        self._sample_time = None
        self._settling_since = None
        self._settle_fault = ''
        self._configurers = {}

    # --- commands from the node ------------------------------------------------------------
    def enable(self, on=True):
        """Walk all drives to OPERATION ENABLED (with fault reset) or to READY TO SWITCH ON."""
        with self._lock:
            self._goal = ol.GOAL_ENABLED if on else ol.GOAL_DISABLED
            self._fault_reset_armed = bool(on)
            self._reset_correction = True
        self.log.info('enable: fault reset and enable every drive' if on
                      else 'disable: every drive to READY TO SWITCH ON (power stage off)')

    def quick_stop(self):
        """Quick stop every drive; they end in SWITCH ON DISABLED (enable again to move)."""
        with self._lock:
            self._goal = ol.GOAL_QUICK_STOP
            self._fault_reset_armed = False
        self.log.warning('quick stop: every drive stops and ends in SWITCH ON DISABLED')

    def motion_blockers(self):
        """Return what keeps the drives from moving now ('' when motion is allowed)."""
        snapshot = self.snapshot()
        if snapshot.motion_allowed:
            return ''
        reasons = [f'{n.name}: {n.message}' for n in snapshot.nodes if n.health != 'ok']
        reasons += snapshot.bus_faults
        not_enabled = [f'{d.name}={s}' for d, s in zip(self.config.drives, snapshot.drive_state)
                       if s != ol.OPERATION_ENABLED]
        if not_enabled:
            reasons.append('not enabled: ' + ', '.join(not_enabled[:4]) + (
                f' and {len(not_enabled) - 4} more' if len(not_enabled) > 4 else ''))
        return '; '.join(reasons) or snapshot.hold_reason or 'starting'

    def zero(self, tolerance=None):
        """
        Re-zero cable drives and encoders at the current (straight) pose; returns offsets.

        With `tolerance` (rad), refused (RuntimeError with the measured angles) unless every
        joint's bending, as the encoders read it now, is below it: zeroing at a bend would
        shift every later command by that bend, past the joint limits.
        """
        with self._control_lock, self._lock:
            counts = [d.position for d in self.drives]
            pitch = [e.pitch for e in self.encoders]
            yaw = [e.yaw for e in self.encoders]
            if any(v is None for v in counts[:-1] + pitch + yaw):
                raise RuntimeError('cannot zero: not every drive and encoder has reported')
            if tolerance is not None:
                raw = np.empty(2 * len(self.encoders))
                raw[0::2], raw[1::2] = pitch, yaw
                angles = self._encoder_scaling.to_angles(raw)
                bending = bending_of(angles[0::2], angles[1::2])
                if np.any(bending > tolerance):
                    bent = ', '.join(
                        f'joint {j + 1}: pitch {angles[2 * j]:.4f}, yaw {angles[2 * j + 1]:.4f}'
                        f' (bending {bending[j]:.4f})' for j in np.flatnonzero(
                            bending > tolerance))
                    raise RuntimeError(
                        f'not zeroed: the encoders do not read straight (bending above '
                        f'{tolerance:.4f} rad at {bent} rad); straighten the snake first')
            zero = np.empty(2 * len(self.encoders))
            zero[0::2], zero[1::2] = pitch, yaw
            self._encoder_scaling = self._encoder_scaling.rezeroed(zero)
            cable_zero = self.generator.zero_cables(np.asarray(counts[:-1] + [0], dtype=float))
            for i, drive in enumerate(self.drives[:-1]):
                if self._targets[i] is not None:
                    self._targets[i] = drive.position
        return {'cable_zero_offsets': cable_zero.tolist(), 'encoder_zero_offsets': zero.tolist()}

    def add_health_callback(self, callback):
        """Call `callback(snapshot)` from the control thread when any node's health changes."""
        self._health_callbacks.append(callback)

    # --- SDO configuration ---------------------------------------------------------------
    def _configure(self, status):
        """
        Configure one node by SDO (two attempts); True when it is configured.

        A boot-up message during the transfer undoes what was written: configure again.
        """
        node = self.network[status.node_id]
        for attempt in range(3):
            with self._lock:
                boots = status.boots
            try:
                self._configurers[status.node_id](node)
            except (canopen.SdoCommunicationError, canopen.SdoAbortedError,
                    can.CanError) as error:
                with self._lock:
                    status.config_error = f'SDO configuration failed: {error}'
                continue
            with self._lock:
                if status.boots == boots:
                    status.configured = True
                    status.config_error = ''
                    return True
        self.log.error('%s (node %d): %s', status.name, status.node_id, status.config_error)
        return False

    def _reconfigure_booted(self):
        """
        Thread: configure again every node whose boot-up undid its configuration.

        Such a node is started (NMT) only while the master is active; activate() starts
        every node. While inactive the thread also judges the nodes' health (heartbeats,
        faults) every heartbeat period: the control cycle that does it while active is off.
        """
        while not self._closing.is_set():
            self._reconfigure.wait(timeout=None if self.active else self.config.heartbeat_period)
            self._reconfigure.clear()
            if self._closing.is_set():
                return
            if not self.active:
                with self._control_lock:
                    if not self.active and self._update_health(self._clock()):
                        self._report_health()
            with self._lock:
                booted = [s for s in self.drives + self.encoders
                          if not s.configured and s.boots]
            for status in booted:
                if self._configure(status):
                    started = self.active
                    if started:
                        self._send_retrying(ol.NMT_COB_ID, bytes([ol.NMT_START,
                                                                  status.node_id]))
                    self.log.warning('%s (node %d) booted after it was configured (power cycle '
                                     'or reset): configured again%s', status.name,
                                     status.node_id, ' and started' if started else '')

    def _write_pdo(self, node, communication, mapping, cob_id, transmission_type, entries):
        sdo = node.sdo
        sdo[communication][1].raw = cob_id | ol.PDO_COB_ID_INVALID
        sdo[communication][2].raw = transmission_type
        sdo[mapping][0].raw = 0
        for sub, entry in enumerate(entries, start=1):
            sdo[mapping][sub].raw = ol.mapping_entry(*entry)
        sdo[mapping][0].raw = len(entries)
        sdo[communication][1].raw = cob_id

    def _configure_drive(self, node, drive):
        c = self.config
        sdo = node.sdo
        sdo[ol.HEARTBEAT_PRODUCER_TIME].raw = int(round(c.heartbeat_period * 1000))
        self._write_pdo(node, ol.RPDO1_COMMUNICATION, ol.RPDO1_MAPPING, drive.rpdo_cob_id,
                        ol.TRANSMISSION_SYNC, ol.DRIVE_RPDO_MAPPING)
        self._write_pdo(node, ol.TPDO1_COMMUNICATION, ol.TPDO1_MAPPING, drive.tpdo_cob_id,
                        ol.TRANSMISSION_SYNC, ol.DRIVE_TPDO_MAPPING)
        value, index = ol.interpolation_period(c.control_period)
        sdo[ol.INTERPOLATION_TIME_PERIOD][1].raw = value
        sdo[ol.INTERPOLATION_TIME_PERIOD][2].raw = index
        sdo[ol.QUICK_STOP_OPTION_CODE].raw = ol.QUICK_STOP_RAMP_THEN_DISABLED
        sdo[ol.SOFTWARE_POSITION_LIMIT][1].raw = drive.min_counts
        sdo[ol.SOFTWARE_POSITION_LIMIT][2].raw = drive.max_counts
        sdo[ol.MODES_OF_OPERATION].raw = ol.MODE_CSP
        mode = sdo[ol.MODES_OF_OPERATION].raw  # read back: a drive may refuse the mode
        if mode != ol.MODE_CSP:
            raise canopen.SdoCommunicationError(f'drive keeps mode {mode}, not CSP (8)')

    def _configure_encoder(self, node, encoder):
        c = self.config
        node.sdo[ol.HEARTBEAT_PRODUCER_TIME].raw = int(round(c.heartbeat_period * 1000))
        self._write_pdo(node, ol.TPDO1_COMMUNICATION, ol.TPDO1_MAPPING, encoder.tpdo_cob_id,
                        int(c.encoder_sync_divider), ol.ENCODER_TPDO_MAPPING)

    # --- Notifier thread: receive only ----------------------------------------------------
    def _subscribe(self, node_id, tpdo_cob_id, status, on_tpdo):
        self.network.subscribe(tpdo_cob_id, lambda _id, data, t: on_tpdo(status, data, t))
        self.network.subscribe(ol.HEARTBEAT_BASE + node_id,
                               lambda _id, data, t: self._on_heartbeat(status, data, t))
        self.network.subscribe(ol.EMCY_BASE + node_id,
                               lambda _id, data, t: self._on_emcy(status, data, t))

    def _frame_time(self, timestamp):
        """
        Receive time of a frame on the master's clock (see the module docstring).

        The bus stamps frames on the wall clock; the offset to the monotonic clock is taken
        now. A stamp that is missing, in the future or over a second old (a bus without
        timestamps, a clock step) is replaced by the time the frame is seen.
        """
        seen = self._clock()
        when = seen
        if self._bus_time and timestamp:
            stamped = timestamp - (time.time() - seen)
            if seen - 1.0 <= stamped <= seen + 0.001:
                when = min(stamped, seen)
        with self._lock:
            self.largest_receive_delay = max(self.largest_receive_delay, seen - when)
            if self._newest_frame is None or when > self._newest_frame:
                self._newest_frame = when
            self._newest_seen = seen
        return when

    def _on_drive_tpdo(self, status, data, timestamp=None):
        if len(data) < ol.DRIVE_TPDO.size:
            return
        statusword, position = ol.DRIVE_TPDO.unpack_from(data)
        now = self._frame_time(timestamp)
        with self._lock:
            status.previous_position, status.previous_pdo_time = status.position, status.pdo_time
            status.statusword, status.position, status.pdo_time = statusword, position, now
        if status is self.drives[self._pacing]:
            with self._answers:  # a SYNC was answered: wake the control thread
                self._answered += 1
                self._answers.notify()
        status.pdo_answer = self._answered

    def _on_encoder_tpdo(self, status, data, timestamp=None):
        if len(data) < ol.ENCODER_TPDO.size:
            return
        pitch, yaw = ol.ENCODER_TPDO.unpack_from(data)
        now = self._frame_time(timestamp)
        with self._lock:
            status.previous_pitch, status.previous_yaw = status.pitch, status.yaw
            status.previous_pdo_time = status.pdo_time
            status.pitch, status.yaw, status.pdo_time = pitch, yaw, now
            status.pdo_answer = self._answered

    def _on_heartbeat(self, status, data, timestamp=None):
        if not data:
            return
        now = self._frame_time(timestamp)
        state = data[0] & 0x7F
        with self._lock:
            if status.heartbeat_time is not None and status.nmt_state is not None:
                self.largest_frame_gap = max(self.largest_frame_gap,
                                             now - status.heartbeat_time)
            status.heartbeat_time = now
            status.nmt_state = state
            if state == ol.NMT_STATE_BOOTUP:
                # Its object dictionary is back at the EDS defaults: no heartbeat, no PDOs.
                # (Also a node that did not answer at start and has just powered up.)
                status.boots += 1
                if status.configured:
                    status.configured = False
                    status.config_error = 'booted (power cycle or reset): configuring again'
                self._reconfigure.set()

    def _on_emcy(self, status, data, timestamp=None):
        if len(data) < 3:
            return
        code, = struct.unpack_from('<H', data)
        now = self._frame_time(timestamp)
        with self._lock:
            status.emcy_code = code
            status.emcy_time = now

    # --- control thread ------------------------------------------------------------------
    def _start_sync(self):
        """
        SYNC by python-can's periodic sender (the kernel's BCM on SocketCAN).

        Where python-can sends it from a thread of its own, that thread ends at the first send
        error unless it has an `on_error`: the master's counts the error and keeps it going.
        """
        message = can.Message(arbitration_id=ol.SYNC_COB_ID, data=b'', is_extended_id=False)
        task = self._bus.send_periodic(message, self.config.control_period)
        if hasattr(task, 'on_error'):
            task.on_error = self._on_sync_error
            _quiet_cyclic_send_errors()
        self._sync_task = task
        self._sync_running = True

    def _on_sync_error(self, error):
        """python-can's SYNC thread met a send error: count it, keep sending (True)."""
        with self._lock:
            self._sync_errors += 1
            self._send_errors += 1
            self._last_send_error = f'SYNC: {error}'
            self._sync_error_time = self._clock()
        return True

    def _check_sync(self):
        if not self._sync_producer or self._sync_task is None:
            return
        if getattr(self._sync_task, 'stopped', False):  # ended anyway: start it again
            self._sync_running = False
            try:
                self._start_sync()
                self._log_event('sync restart', logging.WARNING,
                                'SYNC producer had stopped; restarted')
            except can.CanError as error:
                self._send_error(f'SYNC restart: {error}')

    def _run(self):
        """
        One control cycle per SYNC, paced by the pacing drive's TPDO that answers it.

        SYNC -> TPDOs in -> setpoints -> RPDOs out before the next SYNC, so every drive gets
        exactly one target per SYNC period (a free-running Python clock would drift against the
        SYNC and sometimes send two targets in one period and none in the next, which the
        drives turn into velocity ripple). The pacing drive is the one with the highest COB-ID
        (its TPDO loses arbitration to the others', so when it arrives the whole SYNC's drive
        answers are in); it answers once per SYNC, so counting its answers needs no time
        window. A cycle that ran late finds the next answer already counted and runs at once,
        once, for the newest SYNC. When the pacing drive is silent for 1.5 periods (by the
        master's clock) the cycle runs anyway and the drive answering most recently paces.
        """
        period = self.config.control_period
        handled = 0
        last = self._clock()
        while not self._stop.is_set():
            with self._answers:
                self._answers.wait_for(lambda: self._answered > handled or self._stop.is_set(),
                                       timeout=0.5 * period)
                answered = self._answered > handled
                handled = self._answered
            if self._stop.is_set():
                break
            now = self._clock()
            if not answered:
                if now - last < 1.5 * period:
                    continue
                self._choose_pacing_drive()
            last = now
            try:
                with self._control_lock:
                    self._cycle(now)
            except Exception:  # noqa: B902 - the control loop must survive anything
                self.log.exception('control cycle failed; holding')

    def _choose_pacing_drive(self):
        with self._lock:
            times = [d.pdo_time if d.pdo_time is not None else -np.inf for d in self.drives]
        if np.isfinite(max(times)):
            self._pacing = int(np.argmax(times))

    def _cycle(self, now):
        self.cycles += 1
        changed = self._update_health(now)
        changed = self._update_bus_faults(now) or changed
        with self._lock:
            goal = self._goal
            armed = self._fault_reset_armed
            states = [cia402.state_of(d.statusword) for d in self.drives]
            positions = [d.position for d in self.drives]
            unhealthy = [n for n in self.drives + self.encoders if n.health != 'ok']
            bus_faults = list(self._bus_faults)
        all_enabled = all(s == ol.OPERATION_ENABLED for s in states)
        if (goal, all_enabled) != self._last_goal:
            if goal == ol.GOAL_ENABLED and all_enabled:
                self.log.info('all %d drives OPERATION ENABLED', len(states))
            self._last_goal = (goal, all_enabled)
        if not any(cia402.is_fault(s) for s in states) and all_enabled:
            with self._lock:
                self._fault_reset_armed = False
        motion = goal == ol.GOAL_ENABLED and all_enabled and not unhealthy and not bus_faults
        settling = ''
        if motion and not self._motion_was_allowed:
            settling = self._unsettled(positions)
            if settling:
                motion = False
        settling = self._judge_settling(now, settling)
        if motion and not self._motion_was_allowed:
            with self._lock:
                reset, self._reset_correction = self._reset_correction, False
            try:
                # From the targets the drives hold, which their measured positions have
                # reached (within half a period's step, `_unsettled`): the first new target is
                # within the per-cycle limit of the last one.
                self.generator.reset_from_counts(self._targets, reset_correction=reset)
            except ValueError as error:
                motion = False
                self._hold_reason = f'measured cable lengths inconsistent: {error}'
        if motion:
            encoders = self._encoder_angles() if self.generator.loop is not None else None
            counts = self.generator.step(self._setpoint_time(now), encoders)
            self._hold_reason = (IDLE if self.generator.command_timed_out(now) else '')
        else:
            self.generator.hold()
            counts = None
            if goal != ol.GOAL_ENABLED:
                self._hold_reason = f'drives {goal}'
            elif bus_faults:
                self._hold_reason = 'holding: ' + bus_faults[0]
            elif unhealthy:
                self._hold_reason = 'holding: ' + ', '.join(
                    f'{n.name} {n.health}' for n in unhealthy[:4])
            elif not all_enabled:
                self._hold_reason = 'enabling drives'
            elif settling:
                self._hold_reason = settling
        self._motion_was_allowed = motion
        if self._hold_reason != self._last_hold_reason:
            changed = True
            self._log_hold(self._last_hold_reason, self._hold_reason)
            self._last_hold_reason = self._hold_reason
        frames = []
        for i, drive in enumerate(self.config.drives):
            controlword, target = cia402.drive_command(
                states[i], goal, armed, self._controlwords[i], self._targets[i], positions[i],
                None if counts is None else counts[i], self._ramp_step[i])
            self._controlwords[i] = controlword
            self._targets[i] = target
            frames.append((drive.rpdo_cob_id, ol.DRIVE_RPDO.pack(controlword, target)))
        self._send_frames(frames)
        self._check_sync()
        if changed:
            self._report_health()

    def _report_health(self):
        """Hand a snapshot to every health callback (a change of health or hold reason)."""
        snapshot = self.snapshot()
        for callback in self._health_callbacks:
            try:
                callback(snapshot)
            except Exception:  # noqa: B902 - a callback must not stop the control loop
                self.log.exception('health callback failed')

    def _log_hold(self, before, reason):
        """Hold begins, changes or ends: one INFO line (the faults behind it log their own)."""
        if reason == '':
            self.log.info('following commands' + (f' (was: {before})' if before else ''))
        elif reason == IDLE:
            self.log.info('%s', reason)
        else:
            self.log.info('%s', reason if reason.startswith('holding') else
                          f'holding: {reason}')

    def _judge_settling(self, now, settling):
        """Turn settling that lasts beyond SETTLE_TIMEOUT into a fault; return the hold reason."""
        if not settling:
            if self._settle_fault:
                self._end_event('settle', 'drives settled on their targets: fault over')
            self._settling_since, self._settle_fault = None, ''
            return settling
        if self._settling_since is None:
            self._settling_since = now
        if now - self._settling_since <= SETTLE_TIMEOUT:
            return settling
        self._settle_fault = settling.replace(
            'holding: drives settling on their targets',
            f'drives did not reach their held targets in {SETTLE_TIMEOUT:g} s')
        self._log_event('settle', logging.ERROR, '%s: holding every drive (jammed, or a '
                        'position loop that does not follow)', self._settle_fault)
        return 'holding: ' + self._settle_fault

    def _unsettled(self, positions):
        """Say which drives are still far from the target they hold ('' when none)."""
        far = []
        for i, drive in enumerate(self.config.drives):
            target = self._targets[i]
            if target is None or positions[i] is None:
                far.append(f'{drive.name} (no target yet)')
            elif abs(positions[i] - target) > 0.5 * self.max_target_step[i]:
                far.append(f'{drive.name} ({positions[i] - target:+d} counts)')
        if not far:
            return ''
        return 'holding: drives settling on their targets: ' + ', '.join(far[:4]) + (
            f' and {len(far) - 4} more' if len(far) > 4 else '')

    def _encoder_angles(self):
        """Measured joint angles and each channel's receive time (planner order, NaN: none)."""
        n = len(self.encoders)
        raw = np.full(2 * n, np.nan)
        times = np.full(2 * n, np.nan)
        with self._lock:
            for j, e in enumerate(self.encoders):
                if e.pitch is not None and e.pdo_time is not None:
                    raw[2 * j], raw[2 * j + 1] = e.pitch, e.yaw
                    times[2 * j:2 * j + 2] = e.pdo_time
            scaling = self._encoder_scaling
        return scaling.to_angles(raw), times

    def _setpoint_time(self, now):
        """
        Time the setpoints of this cycle are sampled at: on the SYNC grid, not `now`.

        Cycles start when the TPDOs arrive, which jitters by milliseconds; the drives apply
        the targets at the (kernel-timed) SYNC. Sampling the trajectory at cycle times would
        turn that jitter into velocity ripple (3 ms in 10 ms = 30 %), so the sample time
        advances by whole SYNC periods, at least one per cycle: it never goes back, so the
        targets never step backwards along a trajectory that goes forwards. After a long gap
        (a hold, a stalled process) it is re-anchored at `now`.
        """
        period = self.config.control_period
        previous = self._sample_time
        if previous is None or now - previous > 10 * period:
            sample = now
        else:
            sample = previous + max(1, round((now - previous) / period)) * period
        self._sample_time = sample
        return sample

    def _send_frames(self, frames):
        failed = []
        for cob_id, data in frames:
            try:
                self.network.send_message(cob_id, data)
            except can.CanError as error:
                failed.append((cob_id, data, error))
        lost = []
        for cob_id, data, _ in failed:  # one retry in this cycle; the next cycle sends anew
            try:
                self.network.send_message(cob_id, data)
            except can.CanError as error:
                lost.append(cob_id)
                self._send_error(f'RPDO 0x{cob_id:03X}: {error}', log=False)
        with self._lock:
            self._rpdo_errors += len(lost)
            self._rpdo_failing = self._rpdo_failing + 1 if lost else 0

    def _send_retrying(self, cob_id, data, attempts=5):
        for attempt in range(attempts):
            try:
                self.network.send_message(cob_id, data)
                return True
            except can.CanError as error:
                self._send_error(f'0x{cob_id:03X}: {error}')
                time.sleep(0.01 * (attempt + 1))
        return False

    def _send_error(self, text, log=True):
        with self._lock:
            self._send_errors += 1
            self._last_send_error = text
        if log:
            self._log_event('send error', logging.ERROR, 'CAN send failed (%d so far, '
                            'retrying): %s', self._send_errors, text)

    def _log_event(self, key, level, message, *args):
        """Log an event; a key logged before is repeated only after REPEAT_LOG seconds."""
        now = self._clock()
        last = self._logged.get(key)
        if last is not None and now - last < REPEAT_LOG:
            return
        self._logged[key] = now
        {logging.INFO: self.log.info, logging.WARNING: self.log.warning}.get(
            level, self.log.error)(message, *args)

    def _end_event(self, key, message, *args):
        """Say once, at INFO, that the fault logged under `key` is over."""
        if self._logged.pop(key, None) is not None:
            self.log.info(message, *args)

    def _update_bus_faults(self, now):
        """SYNC or RPDO sends failing for FAILING_CYCLES periods: a bus fault (hold)."""
        period = self.config.control_period
        faults = []
        with self._lock:
            sync_error = self._sync_error_time
            rpdo_failing = self._rpdo_failing
            last = self._last_send_error
        if sync_error is not None and now - sync_error <= FAILING_CYCLES * period:
            faults.append(f'SYNC send failing ({self._sync_errors} errors; bus off or '
                          f'transmit queue full?): {last}')
        if rpdo_failing >= FAILING_CYCLES:
            faults.append(f'RPDO sends failing for {rpdo_failing} cycles ({self._rpdo_errors} '
                          f'lost; bus off or transmit queue full?): {last}')
        if faults:
            self._log_event('bus fault', logging.ERROR, 'CAN bus fault, holding every drive: '
                            '%s', '; '.join(faults))
        elif self._bus_faults:
            self._end_event('bus fault', 'CAN sends succeed again')
        changed = bool(faults) != bool(self._bus_faults)
        with self._lock:
            self._bus_faults = faults
        return changed

    def _update_health(self, now):
        """
        Classify every node (ok / stale / fault); return True when any level changed.

        A cycle that comes late (the control thread itself was starved) does not turn a node
        stale: its frames may be waiting, unprocessed, in the receive queue. The next cycle on
        time decides, so a real silence shows one control period later at most.
        """
        c = self.config
        active = self.active  # inactive: no SYNC, so no TPDO is due (heartbeats still are)
        late = active and self._last_cycle is not None and \
            now - self._last_cycle > 2.5 * c.control_period
        if active:
            self._last_cycle = now
        if late:
            self.late_cycles += 1
        grace = self._started_at is not None and now - self._started_at < max(
            c.heartbeat_timeout, c.encoder_timeout, c.drive_timeout) + 0.05
        changed = False
        events = []
        with self._lock:
            reference = now  # "now" on the frames' time line (module docstring)
            if self._bus_time and self._newest_frame is not None \
                    and now - self._newest_seen <= BUS_SILENCE:
                reference = self._newest_frame
            answered = self._answered
            for node in self.drives + self.encoders:
                pdo_timeout = c.drive_timeout if node.kind == 'drive' else c.encoder_timeout
                # TPDOs answer SYNCs: missing when the others answered more SYNCs since than
                # the timeout holds (a SYNC that comes late delays every answer alike), or,
                # should no drive answer at all, once the timeout and BUS_SILENCE are past.
                pdo_missing = (node.pdo_time is None or node.pdo_answer is None
                               or answered - node.pdo_answer > round(pdo_timeout
                                                                     / c.control_period)
                               or reference - node.pdo_time > pdo_timeout + BUS_SILENCE)
                state = (cia402.decode_state(node.statusword)
                         if node.kind == 'drive' and node.statusword is not None else None)
                if not node.configured:
                    health, level, message = 'stale', ERROR, node.config_error or 'not configured'
                elif state is not None and cia402.is_fault(state):
                    health, level = 'fault', ERROR
                    message = f'fault: {state}, EMCY 0x{node.emcy_code:04X}'
                elif node.emcy_code:  # an active error (EMCY 0x0000 = error reset)
                    health, level = 'fault', ERROR
                    message = f'fault: EMCY 0x{node.emcy_code:04X}'
                elif node.heartbeat_time is None or reference - node.heartbeat_time > \
                        c.heartbeat_timeout:
                    health, level = ('ok', OK) if grace else ('stale', ERROR)
                    message = 'waiting for heartbeat' if grace else 'stale: heartbeat lost'
                elif not active:
                    health, level = 'ok', OK
                    message = 'inactive' + (f', {state.lower()}' if state else '')
                elif pdo_missing:
                    health, level = ('ok', OK) if grace else ('stale', ERROR)
                    message = 'waiting for TPDO' if grace else 'stale: no TPDO'
                elif node.nmt_state != ol.NMT_STATE_OPERATIONAL and not grace:
                    health, level = 'stale', ERROR
                    message = f'NMT state 0x{node.nmt_state:02X}, not operational'
                else:
                    health, level = 'ok', OK
                    message = state.lower() if state else 'ok'
                if late and health == 'stale' and node.health == 'ok':
                    continue  # decided by the next cycle on time
                if health != node.health or level != node.level:
                    changed = True
                node.health, node.level, node.message = health, level, message
                events.append((node, health, message))
        self._log_node_events(events)
        return changed

    def _log_node_events(self, events):
        """
        Log nodes lost and back, one line per cause and cycle (outside the lock).

        A fault is logged once (again after REPEAT_LOG while it lasts); nodes that fail alike
        in one cycle (a SYNC that stopped silences every TPDO) share a line.
        """
        now = self._clock()
        lost, back = {}, {}
        for node, health, message in events:
            key = f'node {node.node_id}'
            label = f'{node.name} (node {node.node_id})'
            if health != 'ok':
                last = self._logged.get(key)
                if last is None or now - last >= REPEAT_LOG:
                    self._logged[key] = now
                    lost.setdefault(message, []).append(label)
            elif self._logged.pop(key, None) is not None:
                back.setdefault(message, []).append(label)
        for message, labels in lost.items():
            self.log.error('%s %s: holding every drive', _listed(labels), message)
        for message, labels in back.items():
            self.log.info('%s back: %s', _listed(labels), message)

    # --- snapshots -----------------------------------------------------------------------
    def snapshot(self):
        """Copy of the master's view: node health, measured joints and feed, hold reason."""
        now = self._clock()
        n = len(self.encoders)
        encoder_period = self.config.control_period * int(self.config.encoder_sync_divider)
        with self._lock:
            nodes = [NodeStatus(**vars(node)) for node in self.drives + self.encoders]
            goal = self._goal
            states = [cia402.state_of(d.statusword) for d in self.drives]
            raw = np.full(2 * n, np.nan)
            previous = np.full(2 * n, np.nan)
            dt = np.full(2 * n, np.nan)
            for j, e in enumerate(self.encoders):
                if e.pitch is not None:
                    raw[2 * j], raw[2 * j + 1] = e.pitch, e.yaw
                if e.previous_pitch is not None:
                    previous[2 * j], previous[2 * j + 1] = e.previous_pitch, e.previous_yaw
                    if now - e.pdo_time <= self.config.encoder_timeout:  # else: stale, 0
                        dt[2 * j:2 * j + 2] = _sample_interval(
                            e.pdo_time - e.previous_pdo_time, encoder_period)
            feed_drive = self.drives[-1]
            feed_counts, feed_previous = feed_drive.position, feed_drive.previous_position
            feed_dt = (_sample_interval(feed_drive.pdo_time - feed_drive.previous_pdo_time,
                                        self.config.control_period)
                       if feed_drive.previous_pdo_time is not None
                       and now - feed_drive.pdo_time <= self.config.drive_timeout else None)
            encoder_scaling = self._encoder_scaling
            times = [e.pdo_time for e in self.encoders if e.pdo_time is not None]
            bus_faults = list(self._bus_faults)
            sync_errors, rpdo_errors = self._sync_errors, self._rpdo_errors
            receive_delay, frame_gap = self.largest_receive_delay, self.largest_frame_gap
        joints = encoder_scaling.to_angles(raw)
        velocities = encoder_scaling.to_rates(raw - previous, dt)
        feed_scaling = self.generator.feed_scaling
        feed = float(feed_scaling.to_position(feed_counts)) if feed_counts is not None else \
            float('nan')
        feed_velocity = 0.0
        if feed_previous is not None and feed_dt:
            feed_velocity = float(feed_scaling.to_velocity(feed_counts - feed_previous,
                                                           feed_dt))
        return Snapshot(
            time=now, nodes=nodes, drive_state=states, goal=goal,
            motion_allowed=self._motion_was_allowed, hold_reason=self._hold_reason,
            joint_positions=joints, joint_velocities=velocities, feed=feed,
            feed_velocity=feed_velocity, sample_time=max(times) if times else None,
            sync_running=self._sync_running,
            send_errors=self._send_errors, last_send_error=self._last_send_error,
            late_cycles=self.late_cycles,
            setpoints=self.generator.status(now), bus_faults=bus_faults,
            sync_errors=sync_errors, rpdo_errors=rpdo_errors,
            largest_receive_delay=receive_delay, largest_frame_gap=frame_gap,
            settle_fault=self._settle_fault)


def _listed(labels, most=6):
    """Return 'a, b and 3 more' for log lines about many nodes."""
    if len(labels) <= most:
        return ', '.join(labels)
    return ', '.join(labels[:most]) + f' and {len(labels) - most} more'


def _sample_interval(received_gap, period):
    """
    Time between two synchronous samples: a whole number of SYNC-derived periods.

    The devices sample at the SYNC, so the true interval is a multiple of the period; the
    receive times only tell how many periods (their jitter would make velocity spikes).
    """
    return max(1, round(received_gap / period)) * period
