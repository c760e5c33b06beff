"""
Simulated snake on a CAN bus (no ROS): CiA 402 drives and joint encoder modules.

Every simulated device is a canopen `LocalNode` (SDO server, NMT slave) with the object
dictionary of `object_layout`, on a python-can bus of its own on the same channel as the master
(normally `virtual`), so the master's code path is exactly the one it runs on `can0`. A
LocalNode neither consumes SYNC nor transmits PDOs, so this module does (ros2_canopen's fake
slave has the same shape):
- drives take controlword and target position from their RPDO (latched at the next SYNC, as
  transmission type 1 says), walk the CiA 402 state machine, follow the target in OPERATION
  ENABLED with a first-order lag (`mock_lag`) and a speed limit (`mock_speed_factor` times the
  command limits), and answer every SYNC with their TPDO (statusword, actual position);
- the joints take the angles the cable lengths imply (`CableModel.joint_angles`, the inverse
  cable model) with an optional cable-elasticity error (`mock_cable_elasticity`: that fraction
  of every length change is lost to stretch); encoder modules send pitch and yaw every
  `encoder_sync_divider`-th SYNC;
- heartbeats of all nodes come from one thread (not one per node), at the time written to 0x1017.
Fault injection: `stop_heartbeat`, `silence_encoder`, `inject_fault` (EMCY + drive FAULT),
`restore`. PDOs are handled only in NMT OPERATIONAL.
"""

import math
import struct
import threading
import time

import can
import canopen
import numpy as np

from snake_path_follower.hardware import object_layout as ol


class _Drive:
    def __init__(self, node, config):
        self.node = node
        self.config = config
        self.state = ol.SWITCH_ON_DISABLED
        self.controlword = 0
        self.pending = None  # (controlword, target) received since the last SYNC
        self.target = None
        self.quick_stop_cycles = 0


class MockRobot:
    """Simulated drives and encoder modules answering the master on a CAN channel."""

    def __init__(self, config, channel=None, interface='virtual', bus=None):
        """Create the devices on `bus`, or on a new bus on (interface, channel)."""
        self.config = config
        self._own_bus = bus is None
        self.bus = bus or can.Bus(interface=interface, channel=channel or config.channel,
                                  receive_own_messages=False)
        self.network = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.1
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.dt = config.control_period
        self.model = config.cable_model()
        scalings = config.servo_scalings()
        feed = config.feed_scaling()
        # The robot's true drive trains: the configured scaling at start (zeroing in the
        # master changes only the master's offsets).
        self._zero = np.array([s.zero_offset for s in scalings] + [feed.zero_offset])
        self._sign_cpm = np.array([s.direction * s.counts_per_metre for s in scalings]
                                  + [feed.direction * feed.counts_per_metre])
        self._pretension = np.array([s.pretension for s in scalings] + [0.0])
        self.positions = self._zero + self._sign_cpm * self._pretension  # straight, feed 0
        speed = [config.max_cable_speed] * config.n_cables + [config.max_feed_speed]
        self._max_step = np.abs(self._sign_cpm) * np.asarray(speed) * config.mock_speed_factor \
            * self.dt
        self._alpha = 1.0 - math.exp(-self.dt / config.mock_lag)
        self._heartbeat_ms = {}
        self.drives = []
        for drive in config.drives:
            node = self.network.create_node(drive.node_id, ol.drive_dictionary(drive.node_id))
            self._take_heartbeat(node)
            self.drives.append(_Drive(node, drive))
        self.encoder_nodes = []
        for encoder in config.encoders:
            node = self.network.create_node(
                encoder.node_id, ol.encoder_dictionary(encoder.node_id, 1))
            self._take_heartbeat(node)
            self.encoder_nodes.append((node, encoder))
        self.joint_angles = (np.zeros(config.n_sections), np.zeros(config.n_sections))
        self._silent_heartbeat = set()
        self._silent_encoder = set()
        self._sync_count = 0
        self.syncs = 0
        self._heartbeat_thread = None

    def _all_nodes(self):
        return [d.node for d in self.drives] + [node for node, _ in self.encoder_nodes]

    def _take_heartbeat(self, node):
        """Handle 0x1017 here (one heartbeat thread for all nodes, not one task per node)."""
        node._write_callbacks.remove(node.nmt.on_write)
        node.add_write_callback(
            lambda index, data, node_id=node.id, **_: self._on_write(node_id, index, data))

    def _on_write(self, node_id, index, data):
        if index == ol.HEARTBEAT_PRODUCER_TIME:
            self._heartbeat_ms[node_id], = struct.unpack_from('<H', data)

    # --- life cycle ----------------------------------------------------------------------
    def start(self):
        """Connect, boot every node (boot-up message, PRE-OPERATIONAL), start heartbeats."""
        self.network.connect()
        for drive in self.drives:
            self.network.subscribe(drive.config.rpdo_cob_id,
                                   lambda _id, data, _t, d=drive: self._on_rpdo(d, data))
        self.network.subscribe(ol.SYNC_COB_ID, self._on_sync)
        for node in self._all_nodes():
            node.nmt.state = 'INITIALISING'  # sends the boot-up message
            node.nmt._state = ol.NMT_STATE_PRE_OPERATIONAL
        self._stop.clear()
        self._heartbeat_thread = threading.Thread(target=self._heartbeats, name='mock_heartbeat',
                                                  daemon=True)
        self._heartbeat_thread.start()
        return self

    def stop(self):
        """Stop heartbeats and the bus listener."""
        self._stop.set()
        if self._heartbeat_thread is not None:
            self._heartbeat_thread.join(timeout=2.0)
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # --- fault injection -------------------------------------------------------------------
    def stop_heartbeat(self, node_id):
        """Make the node stop sending heartbeats (it keeps its PDOs)."""
        with self._lock:
            self._silent_heartbeat.add(node_id)

    def silence_encoder(self, node_id):
        """Make the encoder module stop sending its TPDO (heartbeat goes on)."""
        with self._lock:
            self._silent_encoder.add(node_id)

    def inject_fault(self, node_id, code=0x2310):
        """Put a drive into FAULT with an EMCY (default 0x2310: continuous over-current)."""
        with self._lock:
            for drive in self.drives:
                if drive.node.id == node_id:
                    drive.state = ol.FAULT
                    drive.target = None
                    drive.node.emcy.send(code, 0x01)
                    return
        raise KeyError(f'no simulated drive with node id {node_id}')

    def restore(self, node_id=None):
        """End heartbeat and encoder silence (for one node or all)."""
        with self._lock:
            for silent in (self._silent_heartbeat, self._silent_encoder):
                if node_id is None:
                    silent.clear()
                else:
                    silent.discard(node_id)

    def drive_state(self, node_id):
        """Return the CiA 402 state of a simulated drive."""
        with self._lock:
            return next(d.state for d in self.drives if d.node.id == node_id)

    # --- bus callbacks (the mock's Notifier thread) ---------------------------------------
    def _on_rpdo(self, drive, data):
        if drive.node.nmt._state != ol.NMT_STATE_OPERATIONAL or len(data) < ol.DRIVE_RPDO.size:
            return
        with self._lock:
            drive.pending = ol.DRIVE_RPDO.unpack_from(data)

    def _apply_controlword(self, drive, controlword):
        """Run the CiA 402 device state machine: one transition per received controlword."""
        state = drive.state
        previous = drive.controlword
        drive.controlword = controlword
        if state == ol.FAULT:
            if controlword & ol.CW_BIT_FAULT_RESET and not previous & ol.CW_BIT_FAULT_RESET:
                drive.state = ol.SWITCH_ON_DISABLED
                drive.node.emcy.reset()
            return
        if state == ol.QUICK_STOP_ACTIVE:
            if not controlword & ol.CW_BIT_ENABLE_VOLTAGE:
                drive.state = ol.SWITCH_ON_DISABLED
            return
        if not controlword & ol.CW_BIT_ENABLE_VOLTAGE:
            drive.state = ol.SWITCH_ON_DISABLED
            return
        if not controlword & ol.CW_BIT_QUICK_STOP:
            if state == ol.OPERATION_ENABLED:
                drive.state = ol.QUICK_STOP_ACTIVE
                drive.quick_stop_cycles = 3
            else:
                drive.state = ol.SWITCH_ON_DISABLED
            return
        command = controlword & 0x0F
        if command == ol.CW_SHUTDOWN & 0x0F:
            if state in (ol.SWITCH_ON_DISABLED, ol.SWITCHED_ON, ol.OPERATION_ENABLED):
                drive.state = ol.READY_TO_SWITCH_ON
        elif command == ol.CW_SWITCH_ON:
            if state == ol.READY_TO_SWITCH_ON:
                drive.state = ol.SWITCHED_ON
            elif state == ol.OPERATION_ENABLED:
                drive.state = ol.SWITCHED_ON  # disable operation
        elif command == ol.CW_ENABLE_OPERATION:
            if state == ol.SWITCHED_ON:
                drive.state = ol.OPERATION_ENABLED
                drive.target = None

    def _on_sync(self, _cob_id, _data, _timestamp):
        with self._lock:
            self.syncs += 1
            self._sync_count += 1
            frames = []
            active = np.zeros(len(self.drives), dtype=bool)
            targets = self.positions.copy()
            for i, drive in enumerate(self.drives):
                if drive.node.nmt._state != ol.NMT_STATE_OPERATIONAL:
                    continue
                if drive.pending is not None:
                    controlword, target = drive.pending
                    drive.pending = None
                    self._apply_controlword(drive, controlword)
                    if drive.state == ol.OPERATION_ENABLED:
                        drive.target = target
                if drive.state == ol.QUICK_STOP_ACTIVE:
                    drive.quick_stop_cycles -= 1
                    if drive.quick_stop_cycles <= 0:
                        drive.state = ol.SWITCH_ON_DISABLED
                if drive.state == ol.OPERATION_ENABLED and drive.target is not None:
                    active[i] = True
                    targets[i] = drive.target
            step = np.clip((targets - self.positions) * self._alpha, -self._max_step,
                           self._max_step)
            self.positions = np.where(active, self.positions + step, self.positions)
            for i, drive in enumerate(self.drives):
                if drive.node.nmt._state == ol.NMT_STATE_OPERATIONAL:
                    statusword = ol.STATUSWORD_OF_STATE[drive.state] | ol.SW_REMOTE
                    frames.append((drive.config.tpdo_cob_id, ol.DRIVE_TPDO.pack(
                        statusword, ol.clamp_int32(self.positions[i]))))
            if self._sync_count >= int(self.config.encoder_sync_divider):
                self._sync_count = 0
                frames += self._encoder_frames()
        for cob_id, data in frames:
            try:
                self.network.send_message(cob_id, data)
            except can.CanError:
                pass  # a real device drops a frame it cannot send

    def _encoder_frames(self):
        n = self.config.n_sections
        change = self._pretension[:-1] - (self.positions[:-1] - self._zero[:-1]) \
            / self._sign_cpm[:-1]
        change = change * (1.0 - self.config.mock_cable_elasticity)
        try:
            self.joint_angles = self.model.joint_angles(
                change.reshape(n, 3) + self.model.straight_lengths())
        except ValueError:
            pass  # keep the last angles (lengths no pose can produce)
        pitch, yaw = self.joint_angles
        sign = np.asarray(self.config.encoder_directions, dtype=float)
        zero = np.asarray(self.config.encoder_zero_offsets, dtype=float)
        angles = np.empty(2 * n)
        angles[0::2], angles[1::2] = pitch, yaw
        counts = zero + sign * angles * self.config.encoder_counts_per_rad
        frames = []
        for j, (node, encoder) in enumerate(self.encoder_nodes):
            if node.nmt._state != ol.NMT_STATE_OPERATIONAL or node.id in self._silent_encoder:
                continue
            frames.append((encoder.tpdo_cob_id, ol.ENCODER_TPDO.pack(
                ol.clamp_int32(counts[2 * j]), ol.clamp_int32(counts[2 * j + 1]))))
        return frames

    def _heartbeats(self):
        """One thread for every node's heartbeat (period = the node's 0x1017)."""
        due = {}
        while not self._stop.is_set():
            now = time.monotonic()
            wait = 0.05
            for node in self._all_nodes():
                period = self._heartbeat_ms.get(node.id, 0) / 1000.0
                if period <= 0:
                    continue
                next_time = due.get(node.id, now)
                if now >= next_time:
                    due[node.id] = max(next_time + period, now)
                    with self._lock:
                        silent = node.id in self._silent_heartbeat
                    if not silent:
                        try:
                            self.network.send_message(ol.HEARTBEAT_BASE + node.id,
                                                      [node.nmt._state])
                        except can.CanError:
                            pass
                wait = min(wait, due[node.id] - now)
            self._stop.wait(max(wait, 0.001))
