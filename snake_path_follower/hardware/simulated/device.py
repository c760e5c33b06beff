"""
A CiA 301 device on canopen's LocalNode: NMT slave, SDO server, PDOs, EMCY, heartbeat.

canopen's LocalNode is an SDO server with an object dictionary; what CiA 301 asks of a device
beyond that lives here, in one class, with the reason for every departure from LocalNode:
- NMT (`_DeviceNmt`): reset node / reset communication restore the object dictionary and send
  the boot-up message, then PRE-OPERATIONAL (canopen 2.4.1's NmtSlave only sets its state to
  0 and never boots again); no SDO answer in STOPPED; PDOs only in OPERATIONAL.
- SDO writes (`set_data`, overriding LocalNode's): access type, length and the limits of the
  EDS (LowLimit/HighLimit) are checked, and the PDO rules of CiA 301: a COB-ID changes only
  while the PDO is disabled (bit 31), a mapping only while its PDO is disabled and its
  sub-index 0 is 0, and a mapping is accepted only if every entry is mappable, has the
  object's length and fits into 8 bytes. Each refusal is an SDO abort with the CiA 301 code.
  The device's own behaviour (e.g. the CiA 402 state machine) hooks in through
  `check_write` (may abort) and `written`. LocalNode's write callbacks are not used.
- PDOs from the mapping in the object dictionary (what the master wrote by SDO, or the EDS
  default), not from a fixed layout: an RPDO is decoded by 0x1600, a TPDO packed by 0x1A00.
  Synchronous RPDOs (transmission type 0-240) are applied at the next SYNC, asynchronous
  ones (254, 255) at once; a synchronous TPDO (type N = 1-240) goes out every Nth SYNC
  counted from NMT start, type 0 at a SYNC when its data changed. An RPDO shorter than its
  mapping is not processed and answered by EMCY 0x8210. canopen's PDO classes are for the
  master's side (they neither consume SYNC nor follow a remote mapping), so they are unused.
- EMCY on the COB-ID in 0x1014; the SYNC consumed is 0x080 (0x1005 is stored, not followed).
- Heartbeat: one thread for every simulated node (`HeartbeatProducer`), not one periodic
  task per node as canopen's NmtSlave starts, at the time written to 0x1017.
All bus callbacks run in the network's Notifier thread; state shared with other threads
(fault injection, the heartbeat thread) is guarded by the lock the owner passes in.
"""

import logging
import threading
import time

import can
import canopen
from canopen.nmt import NMT_STATES, NmtSlave
from canopen.objectdictionary import NUMBER_TYPES, ODVariable
from canopen.sdo import SdoAbortedError, SdoServer

from snake_path_follower.hardware import object_layout as ol

LOG = logging.getLogger(__name__)

# SDO abort codes (CiA 301, table "SDO abort codes").
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_WRITE_ONLY = 0x06010001
ABORT_READ_ONLY = 0x06010002
ABORT_NOT_IN_OD = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_LENGTH_MISMATCH = 0x06070010
ABORT_NO_SUBINDEX = 0x06090011
ABORT_INVALID_VALUE = 0x06090030
ABORT_VALUE_TOO_HIGH = 0x06090031
ABORT_VALUE_TOO_LOW = 0x06090032
ABORT_DEVICE_STATE = 0x08000022

EMCY_PDO_LENGTH = 0x8210  # PDO not processed due to length error
STATE_CODE = {name: code for code, name in NMT_STATES.items()}
_NMT_COMMAND_STATE = {ol.NMT_START: ol.NMT_STATE_OPERATIONAL, ol.NMT_STOP: ol.NMT_STATE_STOPPED,
                      ol.NMT_PRE_OPERATIONAL: ol.NMT_STATE_PRE_OPERATIONAL}
_PDO_PAIRS = 4  # RPDO/TPDO 1..4 are looked for in the object dictionary


class _DeviceNmt(NmtSlave):
    """NMT state of a simulated device; commands and boot-up are the device's (see module)."""

    def __init__(self, device):
        super().__init__(device.id, device)
        self._device = device

    def on_command(self, can_id, data, timestamp):
        if len(data) >= 2 and data[1] in (0, self.id):
            self._device.on_nmt_command(data[0])

    def enter(self, state_code):
        """Take NMT state `state_code` (heartbeat byte), through canopen's public state API."""
        command = {ol.NMT_STATE_OPERATIONAL: 'OPERATIONAL', ol.NMT_STATE_STOPPED: 'STOPPED',
                   ol.NMT_STATE_PRE_OPERATIONAL: 'PRE-OPERATIONAL',
                   ol.NMT_STATE_BOOTUP: 'INITIALISING'}[state_code]
        canopen.nmt.NmtBase.send_command(self, canopen.nmt.NMT_COMMANDS[command])

    # The heartbeat comes from the shared HeartbeatProducer, not from a task per node.
    def start_heartbeat(self, heartbeat_time_ms):
        pass

    def stop_heartbeat(self):
        pass

    def update_heartbeat(self):
        pass


class _DeviceSdoServer(SdoServer):
    """canopen's SDO server, silent while the device is STOPPED (CiA 301 NMT state table)."""

    def on_request(self, can_id, data, timestamp):
        if self._node.nmt_state != ol.NMT_STATE_STOPPED:
            super().on_request(can_id, data, timestamp)


class _Pdo:
    """One PDO as the object dictionary configures it (re-read when its objects change)."""

    def __init__(self, device, number, receive):
        self.device = device
        self.receive = receive
        base = ol.RPDO1_COMMUNICATION if receive else ol.TPDO1_COMMUNICATION
        self.communication = base + number - 1
        self.mapping = self.communication + 0x200
        self.pending = None  # synchronous RPDO data received since the last SYNC
        self.sync_count = 0
        self.last_data = None
        self.refresh()

    def refresh(self):
        """Re-read COB-ID, transmission type and mapping from the object dictionary."""
        device = self.device
        self.cob_id = device.value(self.communication, 1, ol.PDO_COB_ID_INVALID)
        self.valid = not self.cob_id & ol.PDO_COB_ID_INVALID
        self.transmission_type = device.value(self.communication, 2, 0)
        count = device.value(self.mapping, 0, 0)
        self.entries = [_split_entry(device.value(self.mapping, sub, 0))
                        for sub in range(1, count + 1)]
        self.bits = sum(bits for _, _, bits in self.entries)


def _split_entry(entry):
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


class HeartbeatProducer:
    """
    Sends the heartbeat of every registered device at its 0x1017 time.

    From its own thread, and also from the thread that answers SYNC (`send_due`, called with
    each SYNC): a real device's heartbeat is timed by its firmware, but a simulation on a
    loaded machine has threads that run late. When the SYNC thread sends what is due with its
    TPDOs, the heartbeats are late only as much as the TPDOs are, which the master's judgement
    on bus time allows for, instead of alone, which looks like a lost node.
    """

    def __init__(self, network, lock):
        self._network = network
        self._lock = lock
        self._devices = []
        self._silent = set()
        self._due = {}  # device id -> monotonic time its next heartbeat is due (under lock)
        self._stop = threading.Event()
        self._thread = None

    def add(self, device):
        self._devices.append(device)

    def silence(self, node_id, silent=True):
        with self._lock:
            (self._silent.add if silent else self._silent.discard)(node_id)

    def start(self):
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name='simulated_heartbeat',
                                        daemon=True)
        self._thread.start()

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def send_due(self, now=None):
        """Send every heartbeat that is due; return the seconds until the next one (<= 0.05)."""
        now = time.monotonic() if now is None else now
        wait = 0.05
        frames = []
        with self._lock:
            for device in self._devices:
                period = device.value(ol.HEARTBEAT_PRODUCER_TIME) / 1000.0 \
                    if device.has(ol.HEARTBEAT_PRODUCER_TIME) else 0.0
                state = device.nmt_state
                if period <= 0 or state == ol.NMT_STATE_BOOTUP:
                    self._due.pop(device.id, None)
                    continue
                next_time = self._due.get(device.id, now)
                if now >= next_time:
                    self._due[device.id] = next_time = max(next_time + period, now)
                    if device.id not in self._silent:
                        frames.append((ol.HEARTBEAT_BASE + device.id, [state]))
                wait = min(wait, next_time - now)
        for cob_id, data in frames:
            try:
                self._network.send_message(cob_id, data)
            except can.CanError:
                pass  # a real device drops a frame it cannot send
        return wait

    def _run(self):
        while not self._stop.is_set():
            self._stop.wait(max(self.send_due(), 0.001))


class SimulatedDevice(canopen.LocalNode):
    """A CiA 301 device (see the module docstring); subclasses add their profile."""

    def __init__(self, node_id, object_dictionary, lock):
        """Create the device from an object dictionary (e.g. canopen.import_od of an EDS)."""
        super().__init__(node_id, object_dictionary)
        self.lock = lock
        self._variables = {}
        self.nmt: _DeviceNmt = _DeviceNmt(self)
        self.sdo = _DeviceSdoServer(ol.SDO_RX_BASE + node_id, ol.SDO_TX_BASE + node_id, self)
        self.rpdos = [_Pdo(self, n, True) for n in range(1, _PDO_PAIRS + 1)
                      if ol.RPDO1_COMMUNICATION + n - 1 in self.object_dictionary]
        self.tpdos = [_Pdo(self, n, False) for n in range(1, _PDO_PAIRS + 1)
                      if ol.TPDO1_COMMUNICATION + n - 1 in self.object_dictionary]
        self._rpdo_callbacks = {}  # cob_id -> callback subscribed on the network
        self._pdo_objects = {pdo.communication: pdo for pdo in self.rpdos + self.tpdos}
        self._pdo_objects.update({pdo.mapping: pdo for pdo in self.rpdos + self.tpdos})

    # --- object dictionary access of the device itself ------------------------------------
    def _lookup(self, index, subindex):
        """Return the OD variable at (index, subindex) or None (cached: read every SYNC)."""
        key = (index, subindex)
        try:
            return self._variables[key]
        except KeyError:
            pass
        variable = None
        if index in self.object_dictionary:
            obj = self.object_dictionary[index]
            if isinstance(obj, ODVariable):
                variable = obj if subindex == 0 else None
            else:  # only what the EDS describes (canopen makes up other ARRAY entries)
                variable = obj.subindices.get(subindex)
        self._variables[key] = variable
        return variable

    def has(self, index, subindex=0):
        return self._lookup(index, subindex) is not None

    def variable(self, index, subindex=0):
        variable = self._lookup(index, subindex)
        if variable is None:
            raise SdoAbortedError(ABORT_NO_SUBINDEX if index in self.object_dictionary
                                  else ABORT_NOT_IN_OD)
        return variable

    def raw(self, index, subindex, variable):
        """Return the object's bytes as LocalNode.get_data would (stored, value, default)."""
        data = self.data_store.get(index, {}).get(subindex)
        if data is None:
            data = variable.encode_raw(variable.value if variable.value is not None
                                       else variable.default)
        return data

    def value(self, index, subindex=0, missing=None):
        """Return the current value of an object (the EDS default until written), or `missing`."""
        variable = self._lookup(index, subindex)
        if variable is None:
            return missing
        data = self.data_store.get(index, {}).get(subindex)
        if data is None:
            return variable.value if variable.value is not None else variable.default
        return variable.decode_raw(data)

    def store(self, index, subindex, value):
        """Set an object from inside the device (no SDO rules); absent objects are skipped."""
        variable = self._lookup(index, subindex)
        if variable is not None:
            self.data_store.setdefault(index, {})[subindex] = variable.encode_raw(value)

    # --- SDO writes (also the path of RPDO data) ------------------------------------------
    def set_data(self, index, subindex, data, check_writable=False):
        """Write an object as CiA 301 allows, or raise SdoAbortedError (see module)."""
        with self.lock:
            obj = self.variable(index, subindex)
            if check_writable and not obj.writable:
                raise SdoAbortedError(ABORT_READ_ONLY)
            if obj.data_type in NUMBER_TYPES and 8 * len(data) != len(obj):
                raise SdoAbortedError(ABORT_LENGTH_MISMATCH)
            value = obj.decode_raw(bytes(data))
            if obj.data_type in NUMBER_TYPES:
                if obj.min is not None and value < obj.min:
                    raise SdoAbortedError(ABORT_VALUE_TOO_LOW)
                if obj.max is not None and value > obj.max:
                    raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
            pdo = self._pdo_objects.get(index)
            if pdo is not None:
                self._check_pdo_write(pdo, index, subindex, value)
            self.check_write(index, subindex, value)
            self.data_store.setdefault(index, {})[subindex] = bytes(data)
            if pdo is not None:
                pdo.refresh()
                if pdo.receive and index == pdo.communication and subindex == 1:
                    self._subscribe_rpdos()
            if index == ol.COB_ID_EMCY:
                self.emcy.cob_id = value & 0x7FF
            self.written(index, subindex, value)

    def check_write(self, index, subindex, value):
        """Refuse a write the device's profile does not allow (raise SdoAbortedError)."""

    def written(self, index, subindex, value):
        """React to a written object (profile behaviour)."""

    def _check_pdo_write(self, pdo, index, subindex, value):
        if index == pdo.communication and subindex == 1:
            if pdo.valid and not value & ol.PDO_COB_ID_INVALID and (value ^ pdo.cob_id) & 0x7FF:
                raise SdoAbortedError(ABORT_INVALID_VALUE)  # a new COB-ID while the PDO exists
        elif index == pdo.communication and subindex == 2:
            allowed = (value <= 240 or value >= 254) if pdo.receive else value <= 240
            if not allowed:
                raise SdoAbortedError(ABORT_INVALID_VALUE)  # e.g. RTR or event-driven TPDO
        elif index == pdo.mapping:
            if pdo.valid:
                raise SdoAbortedError(ABORT_DEVICE_STATE)  # the mapping of an existing PDO
            if subindex == 0:
                self._check_mapping(pdo, value)
            elif self.value(pdo.mapping, 0):
                raise SdoAbortedError(ABORT_DEVICE_STATE)  # entries only while 0:0 = 0
            elif value:
                self._check_entry(pdo, value)

    def _check_entry(self, pdo, entry):
        index, subindex, bits = _split_entry(entry)
        if not self.has(index, subindex):
            raise SdoAbortedError(ABORT_NOT_IN_OD)
        obj = self.variable(index, subindex)
        usable = obj.writable if pdo.receive else obj.readable
        if not obj.pdo_mappable or not usable or bits != len(obj):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        return bits

    def _check_mapping(self, pdo, count):
        if count == 0:
            return
        if not self.has(pdo.mapping, count):
            raise SdoAbortedError(ABORT_VALUE_TOO_HIGH)
        bits = sum(self._check_entry(pdo, self.value(pdo.mapping, sub))
                   for sub in range(1, count + 1))
        if bits > 64:
            raise SdoAbortedError(ABORT_PDO_TOO_LONG)

    # --- NMT ------------------------------------------------------------------------------
    @property
    def nmt_state(self):
        return STATE_CODE.get(self.nmt.state, ol.NMT_STATE_BOOTUP)

    def boot(self):
        """Power on: reset node (defaults of the EDS), boot-up message, PRE-OPERATIONAL."""
        self.on_nmt_command(ol.NMT_RESET_NODE)

    def on_nmt_command(self, command):
        with self.lock:
            if command in (ol.NMT_RESET_NODE, ol.NMT_RESET_COMMUNICATION):
                self.nmt.enter(ol.NMT_STATE_BOOTUP)
                for index in list(self.data_store):
                    if command == ol.NMT_RESET_NODE or 0x1000 <= index < 0x2000:
                        del self.data_store[index]
                if command == ol.NMT_RESET_NODE:
                    self.reset_application()
                for pdo in self.rpdos + self.tpdos:
                    pdo.refresh()
                node_id: int = self.id  # type: ignore[assignment] # a device has an id
                self.emcy.cob_id = self.value(ol.COB_ID_EMCY, 0, ol.EMCY_BASE + node_id) & 0x7FF
                self._subscribe_rpdos()
                try:
                    self.network.send_message(ol.HEARTBEAT_BASE + node_id,
                                              bytes([ol.NMT_STATE_BOOTUP]))
                except can.CanError:
                    pass  # a real device drops a frame it cannot send
                self.nmt.enter(ol.NMT_STATE_PRE_OPERATIONAL)
            elif command in _NMT_COMMAND_STATE:
                if command == ol.NMT_START and self.nmt_state != ol.NMT_STATE_OPERATIONAL:
                    for pdo in self.rpdos + self.tpdos:
                        pdo.pending, pdo.sync_count, pdo.last_data = None, 0, None
                self.nmt.enter(_NMT_COMMAND_STATE[command])

    def reset_application(self):
        """Power-on state of the device's application (profile behaviour)."""

    # --- EMCY -----------------------------------------------------------------------------
    def send_emcy(self, code, register):
        """Send an EMCY (code 0 = error reset) with the error register, and keep 0x1001."""
        self.store(ol.ERROR_REGISTER, 0, register)
        try:
            if code:
                self.emcy.send(code, register)
            else:
                self.emcy.reset(register)
        except can.CanError:
            pass

    # --- PDOs -----------------------------------------------------------------------------
    def _subscribe_rpdos(self):
        for cob_id, callback in self._rpdo_callbacks.items():
            self.network.unsubscribe(cob_id, callback)
        self._rpdo_callbacks = {}
        for pdo in self.rpdos:
            if pdo.valid:
                callback = (lambda _id, data, _t, p=pdo: self._on_rpdo(p, data))
                self._rpdo_callbacks[pdo.cob_id & 0x7FF] = callback
                self.network.subscribe(pdo.cob_id & 0x7FF, callback)

    def _on_rpdo(self, pdo, data):
        with self.lock:
            if self.nmt_state != ol.NMT_STATE_OPERATIONAL or not pdo.valid:
                return
            if 8 * len(data) < pdo.bits:
                # a momentary communication error: EMCY with bits 0 and 4, 0x1001 unchanged
                register = self.value(ol.ERROR_REGISTER, 0, 0) | 0x11
                try:
                    self.emcy.send(EMCY_PDO_LENGTH, register)
                except can.CanError:
                    pass
                return
            if pdo.transmission_type <= 240:
                pdo.pending = bytes(data)
            else:
                self._apply_rpdo(pdo, bytes(data))

    def _apply_rpdo(self, pdo, data):
        offset = 0
        for index, subindex, bits in pdo.entries:
            size = bits // 8
            try:
                self.set_data(index, subindex, data[offset:offset + size])
            except SdoAbortedError as error:
                LOG.debug('node %d: RPDO value for 0x%04X:%02X refused: %s', self.id, index,
                          subindex, error)
            offset += size

    def sync_received(self):
        """At a SYNC: apply the synchronous RPDOs received since the last one."""
        if self.nmt_state != ol.NMT_STATE_OPERATIONAL:
            return
        for pdo in self.rpdos:
            if pdo.pending is not None:
                data, pdo.pending = pdo.pending, None
                self._apply_rpdo(pdo, data)

    def tpdos_due(self):
        """Return the TPDOs this SYNC triggers (counts the SYNC); `tpdo_frames` packs them."""
        if self.nmt_state != ol.NMT_STATE_OPERATIONAL:
            return []
        due = []
        for pdo in self.tpdos:
            if not pdo.valid:
                continue
            kind = pdo.transmission_type
            pdo.sync_count += 1
            if kind == 0 or (1 <= kind <= 240 and pdo.sync_count >= kind):
                pdo.sync_count = 0
                due.append(pdo)
        return due

    def tpdo_frames(self, due):
        """(COB-ID, data) of the TPDOs in `due`, packed from the object dictionary now."""
        frames = []
        for pdo in due:
            data = b''.join(self.raw(index, subindex, self._lookup(index, subindex))
                            for index, subindex, _ in pdo.entries)
            if pdo.transmission_type == 0 and data == pdo.last_data:
                continue  # acyclic synchronous: only when the data changed
            pdo.last_data = data
            frames.append((pdo.cob_id & 0x7FF, data))
        return frames
