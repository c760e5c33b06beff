"""
CANopen master of the snake: CiA 402 drives in CSP and joint encoder modules (no ROS).

Its parts: `node_health` (what each node's frames say, ok / stale / fault), `cia402` (the state
machine, one controlword and target per drive and SYNC), `motion_gate` (when the drives may
move, why they hold), `pacing` (one cycle per SYNC answer, setpoint sample times),
`send_health` (send errors, bus faults), `node_config` (SDO configuration), `master_view`
(snapshots), `cable_model` scalings (counts <-> SI units), `event_log`, `canopen_adapter`
(every workaround for the pinned canopen). This module orchestrates them: life cycle, the
configurer thread, the receive callbacks, the control cycle.
canopen serves NMT (`NmtMaster.send_command`), heartbeats and EMCYs (its consumers'
callbacks) and SDO / PDO configuration; the per-SYNC traffic (19 RPDOs out, 25 TPDOs in) is
plain `struct` on raw frames (issue #13: CPU).

Threads and who owns what:
- the control thread (this module) is the only one that sends on the bus once the master runs:
  once per SYNC (woken by the drives' TPDOs that answer it) it sends one RPDO (controlword +
  target position) to every drive;
- the SYNC comes from python-can's periodic send (kernel-timed on SocketCAN), never from a
  Python loop; where python-can's own thread sends it, its send errors come to
  `SendHealth.sync_error` (counted, the task keeps trying every period) instead of ending it;
- canopen's Notifier thread only receives: TPDOs (decoded here), heartbeats and EMCYs
  (decoded by canopen's NmtMaster / EmcyConsumer, handed to callbacks here) go into
  `node_health` under `self._lock`; nothing there sends or blocks;
- the configurer thread sends only to a node that booted after it was configured (its SDO
  configuration again, then NMT start for that node while active); canopen's send lock orders
  its frames with the control thread's. While inactive (no control thread) it also judges the
  nodes' health every heartbeat period; it sends nothing for that;
- the caller's thread sends only in the life-cycle calls below, never while the control
  thread runs (deactivate stops it before it sends SHUTDOWN).

Lock order (a thread holding one may take only those after it; `doc/CONTRACTS.md`):
1. `_control_lock`: one control cycle, zeroing or inactive health judgement at a time; it
   owns the control state (controlwords, targets, settling, sample time).
2. the SetpointGenerator's own lock (taken inside its methods), under `_control_lock` only.
3. `_lock`: the state shared with the Notifier thread and with `snapshot()` readers (node
   health, goal, hold reason, motion allowed, settle fault, encoder zero).
   Held only to copy fields in or out: never while calling the generator, canopen, the bus
   or a logger. canopen holds its `NmtMaster.state_update` while it runs the heartbeat
   callback, which takes `_lock`; so nothing that holds `_lock` may call into canopen.
4. leaves, never held together with another lock: the condition of `pacing.SyncPacing`
   (its `answered` is written under it only, other threads read the one int, atomic) and
   the lock of `send_health.SendHealth` (send error counts, bus faults).
canopen's `Network.send_lock` is taken inside every send, under none of ours but 1.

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
Staleness is judged on the bus's own time (`node_health`). The socket gets a receive buffer
for a second of frames (`can_bus.RECEIVE_BUFFER`), so frames wait for a late receive thread
instead of being dropped. Events are logged once each (`event_log`).

The module is over 500 lines because what is left is the orchestration above (life cycle,
configurer thread, receive callbacks, control cycle), and all of it shares the state and locks
of the lock order; in one file that order can be checked against every place a lock is taken.
"""

import logging
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import can
import canopen
from canopen.nmt import NMT_COMMANDS
import numpy as np

from snake_path_follower.core.kinematics import bending_of
from snake_path_follower.hardware import canopen_adapter, cia402, object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.can_bus import (
    enlarge_receive_buffer, master_filters, open_bus)
from snake_path_follower.hardware.event_log import EventLog, IDLE
from snake_path_follower.hardware.master_view import copy_samples, measure, Snapshot
from snake_path_follower.hardware.motion_gate import hold_reason, MotionGate, SETTLE_TIMEOUT
from snake_path_follower.hardware.node_config import configure_drive, configure_encoder
from snake_path_follower.hardware.node_health import (
    BUS_SILENCE, ERROR, NodeHealth, NodeStatus, OK, WARN)
from snake_path_follower.hardware.pacing import SyncPacing
from snake_path_follower.hardware.send_health import FAILING_CYCLES, SendHealth
from snake_path_follower.hardware.setpoints import SetpointGenerator

__all__ = ['BUS_SILENCE', 'DriveMaster', 'ERROR', 'FAILING_CYCLES', 'IDLE', 'NodeStatus', 'OK',
           'SETTLE_TIMEOUT', 'Snapshot', 'WARN']

LOG = logging.getLogger(__name__)


class DriveMaster:
    """Owns a canopen.Network on a python-can bus; runs SYNC, the state machine and setpoints."""

    def __init__(self, config: BusConfig, generator: SetpointGenerator,
                 bus: Optional[can.BusABC] = None,
                 logger: Any = None, clock: Callable[[], float] = time.monotonic,
                 sync_producer: bool = True,
                 bus_factory: Optional[Callable[[], can.BusABC]] = None) -> None:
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
        self._events = EventLog(self.log, clock)
        self._sends = SendHealth(config.control_period, clock, self._events)
        self._bus = bus
        self._own_bus = bus is None
        self._bus_factory = bus_factory
        self.network: Optional[canopen.Network] = None
        # The lock order (module docstring): _control_lock, generator, _lock, the leaves.
        self._control_lock = threading.Lock()
        self._lock = threading.Lock()
        self._stop = threading.Event()  # the control thread ends (deactivate)
        self._closing = threading.Event()  # the configurer thread ends (close)
        # Control cycle pacing: the pacing drive's TPDO answers a SYNC (pacing.py).
        self._pacer = SyncPacing([d.tpdo_cob_id for d in config.drives], config.control_period,
                                 clock)
        self._thread: Optional[threading.Thread] = None
        # Frame times: the bus's receive timestamps where the master runs on the real clock
        # (node_health); a test's simulated clock times frames as they are seen.
        self._bus_time = clock is time.monotonic
        self._health = NodeHealth(config, clock, self._bus_time)
        # Largest target change per control period of every drive (counts): the speed limits.
        scalings = generator.scalings
        self.max_target_step = np.array(
            [abs(s.counts_per_metre) * config.max_cable_speed * config.control_period
             for s in scalings] + [abs(generator.feed_scaling.counts_per_metre)
                                   * config.max_feed_speed * config.control_period])
        self._ramp_step = np.maximum(np.floor(self.max_target_step), 1.0)
        # under _lock (shared with the Notifier thread and snapshot readers)
        self._goal = ol.GOAL_DISABLED
        self._fault_reset_armed = False
        self._reset_correction = True  # closed loop: drop the correction at the next start
        self._motion_was_allowed = False
        self._hold_reason = 'starting'
        self._settle_fault = ''
        self._sync_running = False
        self._started_at: Optional[float] = None
        self._encoder_scaling = config.encoder_scaling()  # zero() moves its zero
        # under _control_lock (the control cycle's own)
        self._controlwords = [ol.CW_DISABLE_VOLTAGE] * len(config.drives)
        self._targets: List[Optional[int]] = [None] * len(config.drives)
        self._sync_task: Any = None
        self._last_hold_reason: Optional[str] = None
        self._last_goal: Optional[Tuple[str, bool]] = None
        self._gate = MotionGate([d.name for d in config.drives], self.max_target_step,
                                self._events)
        self._health_callbacks: List[Callable[[Snapshot], None]] = []
        self.cycles = 0
        # A node that boots after it was configured (powered up late, power cycled, reset)
        # is configured again by a thread of its own: SDO transfers block for round trips.
        self._configurers: Dict[int, Callable[[canopen.RemoteNode], None]] = {}
        self._reconfigure = threading.Event()
        self._configurer_thread: Optional[threading.Thread] = None

    @property
    def drives(self) -> List[NodeStatus]:
        """Return the drives' status (read them under no lock only in tests)."""
        return self._health.drives

    @property
    def encoders(self) -> List[NodeStatus]:
        """Return the encoder modules' status."""
        return self._health.encoders

    # --- life cycle ----------------------------------------------------------------------
    # configure() -> activate() -> deactivate() -> activate() ... -> close(); configure()
    # again after close(). start() is configure() + activate(), stop() disables the drives
    # from any of these states and closes.
    @property
    def configured(self) -> bool:
        """Say whether the bus is open and the nodes are configured: from configure on."""
        return self.network is not None

    @property
    def active(self) -> bool:
        """Say whether SYNC and the control cycle run (activate() until deactivate())."""
        return self._thread is not None

    def configure(self) -> None:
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
        network = canopen.Network(self._bus)
        network.NOTIFIER_CYCLE = 0.1  # receive timeout: bounds the time stop() takes
        # (entry of the configuration, status, object dictionary, TPDO decoder, configurer)
        nodes: List[Tuple[Any, ...]] = [
            (d, self._health.drives[i], ol.drive_dictionary(d.node_id), self._on_drive_tpdo,
             lambda node, d=d: configure_drive(node, d, c)) for i, d in enumerate(c.drives)]
        nodes += [(e, self._health.encoders[i],
                   ol.encoder_dictionary(e.node_id, c.encoder_sync_divider),
                   self._on_encoder_tpdo, lambda node, e=e: configure_encoder(node, e, c))
                  for i, e in enumerate(c.encoders)]
        for entry, status, dictionary, on_tpdo, configurer in nodes:
            node = canopen.RemoteNode(entry.node_id, dictionary)
            node.sdo.RESPONSE_TIMEOUT = c.sdo_timeout
            network.add_node(node)
            self._subscribe(network, node, entry.tpdo_cob_id, status, on_tpdo)
            self._configurers[entry.node_id] = configurer
        network.connect()
        self.network = network
        self._sends.retrying(f'0x{ol.NMT_COB_ID:03X}', lambda: network.nmt.send_command(
            NMT_COMMANDS['PRE-OPERATIONAL']))
        for status in self._health.nodes:
            self._configure(status)
        with self._lock:
            self._started_at = self._clock()
        self._closing.clear()
        self._configurer_thread = threading.Thread(
            target=self._reconfigure_booted, name='drive_master_configurer', daemon=True)
        self._configurer_thread.start()

    def activate(self) -> None:
        """Start every node (NMT start), the SYNC and the control thread; drives stay as set."""
        if self.active:
            return
        if self.network is None:
            raise RuntimeError('activate: not configured (call configure first)')
        network = self.network
        with self._control_lock:
            self._health.resume()  # the time inactive is no late cycle
            self._pacer.begin()
            with self._lock:
                self._motion_was_allowed = False
                self._hold_reason = 'starting'
        self._sends.retrying(f'0x{ol.NMT_COB_ID:03X}', lambda: network.nmt.send_command(
            NMT_COMMANDS['OPERATIONAL']))
        with self._lock:
            self._started_at = self._clock()
        if self._sync_producer:
            self._start_sync()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='drive_master', daemon=True)
        self._thread.start()

    def deactivate(self) -> None:
        """Hold every drive's target and disable it (SHUTDOWN); stop SYNC and control cycle."""
        if self.active:
            sent = self._halt()
            self.log.info('deactivate: SHUTDOWN (power stage off) sent to %s at its held '
                          'target; SYNC and the control cycle stopped', self._drives_text(sent))

    def close(self) -> None:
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

    def start(self) -> None:
        """Configure every node, start them, start SYNC and the control thread."""
        self.configure()
        self.activate()

    def stop(self) -> None:
        """Disable the drives (SHUTDOWN, also when inactive), stop SYNC and control, close."""
        if self.configured:
            sent = self._halt()
            self.log.info('shutdown: SHUTDOWN (power stage off) sent to %s; SYNC and the '
                          'control cycle stopped', self._drives_text(sent))
        self.close()

    def _drives_text(self, sent: int) -> str:
        total = len(self.config.drives)
        if sent == total:
            return f'every drive ({total})'
        return (f'{sent} of {total} drives (the others never reported a position this '
                'session: any target would be a guess)')

    def _halt(self) -> int:
        """
        Stop the control thread and the SYNC, then send every drive SHUTDOWN at its target.

        Return how many drives were sent SHUTDOWN (those with a known target or position).

        The RPDOs are synchronous: a drive acts on one at the next SYNC. As SYNC producer the
        master sends that one SYNC itself, after the periodic SYNC has stopped; otherwise the
        SYNC producer's next SYNC applies it.
        """
        if self._thread is not None:
            with self._lock:
                self._goal = ol.GOAL_DISABLED
                self._fault_reset_armed = False
            self._stop.set()
            self._pacer.wake()
            self._thread.join(timeout=2.0)
            self._thread = None
            self._reconfigure.set()  # the configurer thread watches health from now on
        network = self.network
        assert network is not None  # configured: both callers check it
        with self._control_lock:
            self.generator.hold()
            if self._sync_task is not None:
                try:
                    self._sync_task.stop()
                except Exception:  # noqa: B902 - a stopped task may raise on stop; stopping
                    pass
                self._sync_task = None
            with self._lock:
                self._sync_running = False
                positions = [d.position for d in self._health.drives]
            sent = 0
            for i, drive in enumerate(self.config.drives):
                # The target it holds, else where it said it is. A drive never heard of by
                # PDO this session is sent nothing: a target would be a guess. (Before
                # activate it is NMT pre-operational since configure, where no PDO acts.)
                target = self._targets[i] if self._targets[i] is not None else positions[i]
                if target is None:
                    continue
                sent += 1
                self._controlwords[i] = ol.CW_SHUTDOWN
                try:
                    network.send_message(drive.rpdo_cob_id,
                                         ol.DRIVE_RPDO.pack(ol.CW_SHUTDOWN, target))
                except (can.CanError, RuntimeError):
                    pass
        if self._sync_producer:
            self._sends.retrying(f'0x{ol.SYNC_COB_ID:03X}', network.sync.transmit, attempts=2)
        with self._lock:
            self._motion_was_allowed = False
            self._hold_reason = 'inactive: drives disabled, nothing sent'
        return sent

    def _reset_session(self) -> None:
        """Forget what the last configure() .. close() learnt of the nodes (a fresh bus)."""
        c = self.config
        with self._control_lock:
            with self._lock:
                self._health = NodeHealth(c, self._clock, self._bus_time)
                self._goal = ol.GOAL_DISABLED
                self._fault_reset_armed = False
                self._motion_was_allowed = False
                self._reset_correction = True
                self._hold_reason = 'inactive: configured, nothing sent'
                self._settle_fault = ''
            self._controlwords = [ol.CW_DISABLE_VOLTAGE] * len(c.drives)
            self._targets = [None] * len(c.drives)
            self._last_hold_reason = None
            self._last_goal = None
            self._gate.reset()
            self._configurers = {}
            self._events.reset()
            self._sends.reset()
        self._pacer.reset()

    # --- commands from the node ------------------------------------------------------------
    def enable(self, on: bool = True) -> None:
        """Walk all drives to OPERATION ENABLED (with fault reset) or to READY TO SWITCH ON."""
        with self._lock:
            self._goal = ol.GOAL_ENABLED if on else ol.GOAL_DISABLED
            self._fault_reset_armed = bool(on)
            self._reset_correction = True
        self.log.info('enable: fault reset and enable every drive' if on
                      else 'disable: every drive to READY TO SWITCH ON (power stage off)')

    def quick_stop(self) -> None:
        """Quick stop every drive; they end in SWITCH ON DISABLED (enable again to move)."""
        with self._lock:
            self._goal = ol.GOAL_QUICK_STOP
            self._fault_reset_armed = False
        self.log.warning('quick stop: every drive stops and ends in SWITCH ON DISABLED')

    def motion_blockers(self) -> str:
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

    def zero(self, tolerance: Optional[float] = None) -> Dict[str, list]:
        """
        Re-zero cable drives and encoders at the current (straight) pose; returns offsets.

        With `tolerance` (rad), refused (RuntimeError with the measured angles) unless every
        joint's bending, as the encoders read it now, is below it: zeroing at a bend would
        shift every later command by that bend, past the joint limits. Holds `_control_lock`
        throughout (no control cycle meanwhile), and the generator's lock and `_lock` one
        after the other, never nested (the lock order).
        """
        with self._control_lock:
            with self._lock:
                counts = [d.position for d in self._health.drives]
                pitch = [e.pitch for e in self._health.encoders]
                yaw = [e.yaw for e in self._health.encoders]
                scaling = self._encoder_scaling
            if any(v is None for v in counts[:-1] + pitch + yaw):
                raise RuntimeError('cannot zero: not every drive and encoder has reported')
            raw = np.empty(2 * len(pitch))
            raw[0::2], raw[1::2] = pitch, yaw
            if tolerance is not None:
                angles = scaling.to_angles(raw)
                bending = bending_of(angles[0::2], angles[1::2])
                if np.any(bending > tolerance):
                    bent = ', '.join(
                        f'joint {j + 1}: pitch {angles[2 * j]:.4f}, yaw {angles[2 * j + 1]:.4f}'
                        f' (bending {bending[j]:.4f})' for j in np.flatnonzero(
                            bending > tolerance))
                    raise RuntimeError(
                        f'not zeroed: the encoders do not read straight (bending above '
                        f'{tolerance:.4f} rad at {bent} rad); straighten the snake first')
            cable_zero = self.generator.zero_cables(np.asarray(counts[:-1] + [0], dtype=float))
            with self._lock:
                self._encoder_scaling = scaling.rezeroed(raw)
            for i in range(len(counts) - 1):
                if self._targets[i] is not None:
                    self._targets[i] = counts[i]
        return {'cable_zero_offsets': cable_zero.tolist(), 'encoder_zero_offsets': raw.tolist()}

    def add_health_callback(self, callback: Callable[[Snapshot], None]) -> None:
        """Call `callback(snapshot)` from the control thread when any node's health changes."""
        self._health_callbacks.append(callback)

    # --- SDO configuration ---------------------------------------------------------------
    def _configure(self, status: NodeStatus) -> bool:
        """
        Configure one node by SDO (three attempts); True when it is configured.

        A boot-up message during the transfer undoes what was written: configure again.
        An attempt that failed waits one SDO timeout before the next: an answer that came too
        late for it (a loaded machine) is then in, and canopen's client drops it at the next
        request, instead of taking it for the answer to that request ("Unexpected response").
        """
        assert self.network is not None  # configured
        node = self.network[status.node_id]
        assert isinstance(node, canopen.RemoteNode)  # configure() adds only RemoteNodes
        for attempt in range(3):
            if attempt:
                time.sleep(self.config.sdo_timeout)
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
        with self._lock:
            error_text = status.config_error
        self.log.error('%s (node %d): %s', status.name, status.node_id, error_text)
        return False

    def _reconfigure_booted(self) -> None:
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
                booted = [s for s in self._health.nodes if not s.configured and s.boots]
            for status in booted:
                if self._configure(status):
                    started = self.active
                    network = self.network
                    if started and network is not None:
                        nmt = network[status.node_id].nmt
                        self._sends.retrying(f'0x{ol.NMT_COB_ID:03X}', lambda: nmt.send_command(
                            NMT_COMMANDS['OPERATIONAL']))
                    self.log.warning('%s (node %d) booted after it was configured (power cycle '
                                     'or reset): configured again%s', status.name,
                                     status.node_id, ' and started' if started else '')

    # --- Notifier thread: receive only ----------------------------------------------------
    def _subscribe(self, network: canopen.Network, node: canopen.RemoteNode, tpdo_cob_id: int,
                   status: NodeStatus, on_tpdo: Callable[..., None]) -> None:
        """Subscribe TPDOs raw (hot path, issue #13), heartbeats and EMCYs by canopen."""
        network.subscribe(tpdo_cob_id, lambda _id, data, t: on_tpdo(status, data, t))
        node.nmt.add_heartbeat_callback(
            lambda state: self._on_heartbeat(status, state, node.nmt.timestamp))
        canopen_adapter.on_emcy(
            node.emcy, lambda entry: self._on_emcy(status, entry.code, entry.timestamp))

    def _on_drive_tpdo(self, status: NodeStatus, data: bytes,
                       timestamp: Optional[float] = None) -> None:
        if len(data) < ol.DRIVE_TPDO.size:
            return
        statusword, position = ol.DRIVE_TPDO.unpack_from(data)
        pacing = status is self._health.drives[self._pacer.pacing]
        answered = self._pacer.answered + pacing  # with this answer (only this thread counts)
        with self._lock:
            when = self._health.frame_time(timestamp)
            self._health.drive_tpdo(status, statusword, position, when, answered)
        if pacing:
            self._pacer.count()  # a SYNC was answered: wake the control thread

    def _on_encoder_tpdo(self, status: NodeStatus, data: bytes,
                         timestamp: Optional[float] = None) -> None:
        if len(data) < ol.ENCODER_TPDO.size:
            return
        pitch, yaw = ol.ENCODER_TPDO.unpack_from(data)
        answered = self._pacer.answered
        with self._lock:
            when = self._health.frame_time(timestamp)
            self._health.encoder_tpdo(status, pitch, yaw, when, answered)

    def _on_heartbeat(self, status: NodeStatus, state: int, timestamp: Optional[float]) -> None:
        """Take a heartbeat from canopen's NmtMaster (it holds its state_update lock)."""
        with self._lock:
            booted = self._health.heartbeat(status, state, self._health.frame_time(timestamp))
        if booted:
            self._reconfigure.set()

    def _on_emcy(self, status: NodeStatus, code: int, timestamp: Optional[float]) -> None:
        """Take an EMCY from canopen's EmcyConsumer."""
        with self._lock:
            self._health.emcy(status, code, self._health.frame_time(timestamp))

    # --- control thread ------------------------------------------------------------------
    def _start_sync(self) -> None:
        """SYNC by python-can's periodic sender (the kernel's BCM on SocketCAN)."""
        assert self._bus is not None  # configured
        self._sync_task = canopen_adapter.start_sync(
            self._bus, ol.SYNC_COB_ID, self.config.control_period, self._sends.sync_error)
        with self._lock:
            self._sync_running = True

    def _check_sync(self) -> None:
        if not self._sync_producer or self._sync_task is None:
            return
        if canopen_adapter.sync_stopped(self._sync_task):  # ended anyway: start it again
            with self._lock:
                self._sync_running = False
            try:
                self._start_sync()
                self._events.event('sync restart', logging.WARNING,
                                   'SYNC producer had stopped; restarted')
            except can.CanError as error:
                self._sends.error(f'SYNC restart: {error}')

    def _run(self) -> None:
        """Run one control cycle per SYNC, paced by the pacing drive's answer (pacing.py)."""
        while True:
            now = self._pacer.next_cycle(self._stop, self._drive_times)
            if now is None:
                return
            try:
                with self._control_lock:
                    self._cycle(now)
            except Exception:  # noqa: B902 - the control loop must survive anything
                self.log.exception('control cycle failed; holding')

    def _drive_times(self) -> List[Optional[float]]:
        with self._lock:
            return [d.pdo_time for d in self._health.drives]

    def _cycle(self, now: float) -> None:
        """One control cycle (under `_control_lock`): judge, decide, send every drive's RPDO."""
        self.cycles += 1
        changed = self._update_health(now)
        changed = self._sends.update(now) or changed
        bus_faults = self._sends.faults()
        assert self.network is not None  # the control thread runs only while configured
        network = self.network
        with self._lock:
            goal = self._goal
            armed = self._fault_reset_armed
            states = [cia402.state_of(d.statusword) for d in self._health.drives]
            positions = [d.position for d in self._health.drives]
            unhealthy = [f'{n.name} {n.health}' for n in self._health.nodes if n.health != 'ok']
            was_allowed = self._motion_was_allowed
            hold = self._hold_reason
        all_enabled = all(s == ol.OPERATION_ENABLED for s in states)
        if (goal, all_enabled) != self._last_goal:
            if goal == ol.GOAL_ENABLED and all_enabled:
                self.log.info('all %d drives OPERATION ENABLED', len(states))
            self._last_goal = (goal, all_enabled)
        if not any(cia402.is_fault(s) for s in states) and all_enabled:
            with self._lock:
                self._fault_reset_armed = False
        motion, settling, settle_fault = self._gate.allows(
            now, goal, all_enabled, unhealthy, bus_faults, was_allowed, self._targets, positions)
        if motion and not was_allowed:
            with self._lock:
                reset, self._reset_correction = self._reset_correction, False
            try:
                # From the targets the drives hold, which their measured positions have
                # reached (within half a period's step, `MotionGate`): the first new target is
                # within the per-cycle limit of the last one.
                self.generator.reset_from_counts(self._targets, reset_correction=reset)
            except ValueError as error:
                motion = False
                hold = f'measured cable lengths inconsistent: {error}'
        if motion:
            encoders = self._encoder_angles() if self.generator.loop is not None else None
            counts = self.generator.step(self._pacer.sample_time(now), encoders)
            hold = IDLE if self.generator.command_timed_out(now) else ''
        else:
            self.generator.hold()
            counts = None
            hold = hold_reason(goal, bus_faults, unhealthy, all_enabled, settling, hold)
        with self._lock:
            self._motion_was_allowed = motion
            self._hold_reason = hold
            self._settle_fault = settle_fault
        if hold != self._last_hold_reason:
            changed = True
            self._events.hold(self._last_hold_reason, hold)
            self._last_hold_reason = hold
        frames = []
        for i, drive in enumerate(self.config.drives):
            command = cia402.drive_command(
                states[i], goal, armed, self._controlwords[i], self._targets[i], positions[i],
                None if counts is None else counts[i], self._ramp_step[i])
            if command is None:
                continue  # position unknown: no target to justify
            controlword, target = command
            self._controlwords[i] = controlword
            self._targets[i] = target
            frames.append((drive.rpdo_cob_id, ol.DRIVE_RPDO.pack(controlword, target)))
        self._sends.send_frames(network, frames)
        self._check_sync()
        if changed:
            self._report_health()

    def _report_health(self) -> None:
        """Hand a snapshot to every health callback (a change of health or hold reason)."""
        snapshot = self.snapshot()
        for callback in self._health_callbacks:
            try:
                callback(snapshot)
            except Exception:  # noqa: B902 - a callback must not stop the control loop
                self.log.exception('health callback failed')

    def _encoder_angles(self) -> Tuple[np.ndarray, np.ndarray]:
        """Measured joint angles and each channel's receive time (planner order, NaN: none)."""
        n = len(self.config.encoders)
        raw = np.full(2 * n, np.nan)
        times = np.full(2 * n, np.nan)
        with self._lock:
            for j, e in enumerate(self._health.encoders):
                if e.pitch is not None and e.pdo_time is not None:
                    raw[2 * j], raw[2 * j + 1] = e.pitch, e.yaw
                    times[2 * j:2 * j + 2] = e.pdo_time
            scaling = self._encoder_scaling
        return scaling.to_angles(raw), times

    def _update_health(self, now: float) -> bool:
        """Judge every node (node_health) and log what changed; True when any level changed."""
        with self._lock:
            changed, events = self._health.judge(now, self.active, self._pacer.answered,
                                                 self._started_at)
        self._events.nodes(events)
        return changed

    # --- snapshots -----------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        """Copy of the master's view: node health, measured joints and feed, hold reason."""
        now = self._clock()
        with self._lock:
            health = self._health
            samples = copy_samples(health, now, self.config)
            nodes = [NodeStatus(**vars(node)) for node in health.nodes]
            drive_state = [cia402.state_of(d.statusword) for d in health.drives]
            goal, motion_allowed = self._goal, self._motion_was_allowed
            hold_reason, sync_running = self._hold_reason, self._sync_running
            late_cycles, settle_fault = health.late_cycles, self._settle_fault
            receive_delay, frame_gap = health.largest_receive_delay, health.largest_frame_gap
            encoder_scaling = self._encoder_scaling
        measured = measure(samples, encoder_scaling, self.generator.feed_scaling)
        sends = self._sends.counts()
        return Snapshot(
            time=now, nodes=nodes, drive_state=drive_state, goal=goal,
            motion_allowed=motion_allowed, hold_reason=hold_reason,
            joint_positions=measured.joint_positions,
            joint_velocities=measured.joint_velocities, feed=measured.feed,
            feed_velocity=measured.feed_velocity, sample_time=measured.sample_time,
            sync_running=sync_running, send_errors=sends.send_errors,
            last_send_error=sends.last_send_error, late_cycles=late_cycles,
            setpoints=self.generator.status(now), bus_faults=sends.bus_faults,
            sync_errors=sends.sync_errors, rpdo_errors=sends.rpdo_errors,
            largest_receive_delay=receive_delay, largest_frame_gap=frame_gap,
            settle_fault=settle_fault)

    @property
    def late_cycles(self) -> int:
        """Control cycles that came late (the control thread was starved)."""
        with self._lock:
            return self._health.late_cycles

    @property
    def largest_receive_delay(self) -> float:
        """Return the largest time (s) from a frame's receipt to its processing."""
        with self._lock:
            return self._health.largest_receive_delay
