"""
Simulated snake on a CAN bus (no ROS): CiA 402 drives and joint encoder modules.

Every simulated device is a CANopen device built from its EDS (`hardware/eds/`, or the files
the configuration names in `drive_eds` / `encoder_eds`) by canopen.import_od: drives are
`simulated.drive.Cia402Drive` (CiA 402 state machine by SDO or RPDO, CSP), encoder modules
`simulated.encoder.EncoderModule`; both follow CiA 301 (`simulated.device`). They sit on a
python-can bus of their own on the same channel as the master (normally `virtual`), so the
master's code path is exactly the one it runs on `can0`, and any other CANopen master (e.g.
canopen's BaseNode402) can drive them the same way. This module adds the physics and the SYNC:
- at every SYNC the devices latch their synchronous RPDOs; a drive in OPERATION ENABLED and
  CSP follows its target with a first-order lag (`mock_lag`) and a speed limit
  (`mock_speed_factor` times the command limits); then every device sends the TPDOs its
  transmission type asks for, packed from its object dictionary;
- the joints take the angles the cable lengths imply (`CableModel.joint_angles`, the inverse
  cable model) with an optional cable-elasticity error (`mock_cable_elasticity`: that fraction
  of every length change is lost to stretch), sampled when an encoder module sends;
- heartbeats of all nodes come from one thread (not one per node), at the time written to 0x1017,
  and those due at a SYNC go out with its TPDOs (simulated/device.py HeartbeatProducer).
Fault injection: `stop_heartbeat`, `silence_encoder`, `inject_fault` (EMCY + drive FAULT),
`restore`.
"""

import math
import threading
from typing import Optional

import can
import canopen
import numpy as np

from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.eds_check import eds_paths
from snake_path_follower.hardware.simulated.device import HeartbeatProducer
from snake_path_follower.hardware.simulated.drive import Cia402Drive
from snake_path_follower.hardware.simulated.encoder import EncoderModule


class MockRobot:
    """Simulated drives and encoder modules answering the master on a CAN channel."""

    def __init__(self, config: BusConfig, channel: Optional[str] = None,
                 interface: str = 'virtual', bus: Optional[can.BusABC] = None) -> None:
        """Create the devices on `bus`, or on a new bus on (interface, channel)."""
        self.config = config
        self._own_bus = bus is None
        self.bus = bus or can.Bus(interface=interface, channel=channel or config.channel,
                                  receive_own_messages=False)
        self.network = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.1
        self._lock = threading.RLock()
        self.dt = config.control_period
        self.model = config.cable_model()
        scalings = config.servo_scalings()
        feed = config.feed_scaling()
        self._encoder_scaling = config.encoder_scaling()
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
        self._jammed = np.zeros(len(config.drives), dtype=bool)  # fault injection
        drive_eds, encoder_eds = eds_paths(config)
        self.drives = [Cia402Drive(d.node_id, canopen.import_od(drive_eds, d.node_id),
                                   self._lock) for d in config.drives]
        self.encoders = [EncoderModule(e.node_id, canopen.import_od(encoder_eds, e.node_id),
                                       self._lock) for e in config.encoders]
        for device in self._devices():
            self.network.add_node(device)
        self.heartbeat = HeartbeatProducer(self.network, self._lock)
        for device in self._devices():
            self.heartbeat.add(device)
        self.joint_angles = (np.zeros(config.n_sections), np.zeros(config.n_sections))
        self.syncs = 0

    def _devices(self):
        return self.drives + self.encoders

    # --- life cycle ----------------------------------------------------------------------
    def start(self) -> 'MockRobot':
        """Connect, power every device on (boot-up message, PRE-OPERATIONAL), heartbeats."""
        self.network.connect()
        self.network.subscribe(ol.SYNC_COB_ID, self._on_sync)
        with self._lock:
            for i, drive in enumerate(self.drives):
                drive.set_position(self.positions[i])
            for device in self._devices():
                device.boot()
        self.heartbeat.start()
        return self

    def stop(self) -> None:
        """Stop heartbeats and the bus listener."""
        self.heartbeat.stop()
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # --- fault injection -------------------------------------------------------------------
    def _device(self, devices, node_id, what):
        for device in devices:
            if device.id == node_id:
                return device
        raise KeyError(f'no simulated {what} with node id {node_id}')

    def stop_heartbeat(self, node_id: int) -> None:
        """Make the node stop sending heartbeats (it keeps its PDOs)."""
        self._device(self._devices(), node_id, 'node')
        self.heartbeat.silence(node_id)

    def silence_encoder(self, node_id: int) -> None:
        """Make the encoder module stop sending its TPDO (heartbeat goes on)."""
        encoder = self._device(self.encoders, node_id, 'encoder module')
        with self._lock:
            encoder.silent = True

    def inject_fault(self, node_id: int, code: int = 0x2310) -> None:
        """Put a drive into FAULT with an EMCY (default 0x2310: continuous over-current)."""
        self._device(self.drives, node_id, 'drive').fault(code)

    def jam(self, node_id: int) -> None:
        """Make a drive stop moving without a fault of its own (a jammed cable)."""
        drive = self._device(self.drives, node_id, 'drive')
        with self._lock:
            self._jammed[self.drives.index(drive)] = True

    def reboot(self, node_id: int) -> None:
        """Power-cycle one device: EDS defaults (no heartbeat, no PDOs), boot-up message."""
        self._device(self._devices(), node_id, 'node').boot()

    def restore(self, node_id: Optional[int] = None) -> None:
        """End heartbeat and encoder silence and jams (for one node or all)."""
        with self._lock:
            for device in self._devices():
                if node_id is None or device.id == node_id:
                    self.heartbeat.silence(device.id, False)
            for encoder in self.encoders:
                if node_id is None or encoder.id == node_id:
                    encoder.silent = False
            for i, drive in enumerate(self.drives):
                if node_id is None or drive.id == node_id:
                    self._jammed[i] = False

    def drive_state(self, node_id: int) -> str:
        """Return the CiA 402 state of a simulated drive."""
        drive = self._device(self.drives, node_id, 'drive')
        with self._lock:
            return drive.state

    # --- SYNC (the mock's Notifier thread) ------------------------------------------------
    def _on_sync(self, _cob_id, _data, _timestamp):
        with self._lock:
            self.syncs += 1
            active = np.zeros(len(self.drives), dtype=bool)
            targets = self.positions.copy()
            for i, drive in enumerate(self.drives):
                drive.sync_received()
                drive.sync_tick()
                target = drive.setpoint()
                if target is not None:
                    active[i] = True
                    targets[i] = target
            step = np.clip((targets - self.positions) * self._alpha, -self._max_step,
                           self._max_step)
            self.positions = np.where(active & ~self._jammed, self.positions + step,
                                      self.positions)
            for i, drive in enumerate(self.drives):
                drive.set_position(self.positions[i])
            frames = []
            for drive in self.drives:
                frames += drive.tpdo_frames(drive.tpdos_due())
            due = [(encoder, encoder.tpdos_due()) for encoder in self.encoders]
            if any(pdos for _, pdos in due):
                self._sample_encoders()
            for encoder, pdos in due:
                frames += encoder.tpdo_frames(pdos)
        for cob_id, data in frames:
            try:
                self.network.send_message(cob_id, data)
            except can.CanError:
                pass  # a real device drops a frame it cannot send
        self.heartbeat.send_due()  # with the TPDOs: late only as much as they are

    def _sample_encoders(self):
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
        angles = np.empty(2 * n)
        angles[0::2], angles[1::2] = pitch, yaw
        counts = self._encoder_scaling.to_counts(angles)
        for j, encoder in enumerate(self.encoders):
            encoder.set_angles(counts[2 * j], counts[2 * j + 1])
