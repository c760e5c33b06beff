"""
CANopen object layout of the snake's drives and joint encoder modules: the one place it is defined.

Everything the master writes or reads on the bus, and everything the simulated devices answer,
comes from this module (no ROS here).

Nodes
    Cable drives and the feed drive are CiA 402 servo drives in cyclic synchronous position
    mode (CSP, mode 8). Each joint has an encoder module (a CANopen node of its own) that
    measures the joint's pitch and yaw. Node ids come from the YAML configuration.

COB-IDs (CiA 301 pre-defined connection set, overridable per node in the YAML)
    NMT 0x000, SYNC 0x080, EMCY 0x080 + id, TPDO1 0x180 + id, RPDO1 0x200 + id,
    SDO server->client 0x580 + id, client->server 0x600 + id, heartbeat 0x700 + id.

Drive (CiA 402) objects and PDOs
    0x6040 controlword (U16), 0x6041 statusword (U16), 0x6060 modes of operation (I8, 8 = CSP),
    0x6061 modes of operation display (I8), 0x6064 position actual value (I32, counts),
    0x607A target position (I32, counts), 0x60C2:01/02 interpolation time period (U8 value,
    I8 index: period = value * 10^index s; must equal the SYNC period), 0x605A quick stop
    option code (I16, 2 = ramp with the quick stop deceleration, then switch on disabled),
    0x607D:01/02 software position limits (I32), 0x1017 producer heartbeat time (U16, ms).
    RPDO1 (master -> drive, transmission type 1: latched at the next SYNC), 6 bytes:
        bytes 0-1 controlword (U16 little endian), bytes 2-5 target position (I32 counts).
    TPDO1 (drive -> master, transmission type 1: sent after every SYNC), 6 bytes:
        bytes 0-1 statusword (U16), bytes 2-5 position actual value (I32 counts).
    Scaling counts <-> cable length change or feed position: cable_model.ServoScaling and
    FeedScaling, parameters from the YAML.

Encoder module objects and PDO (CiA 406 encoder profile, multi-sensor device)
    0x6020:01 pitch angle (I32 counts), 0x6020:02 yaw angle (I32 counts): CiA 406's position
    value of a multi-sensor device, one channel per angle; 0x1017 heartbeat.
    TPDO1 (transmission type N: sent after every Nth SYNC, N = encoder_sync_divider), 8 bytes:
        bytes 0-3 pitch (I32), bytes 4-7 yaw (I32).
    Scaling: angle (rad) = direction * (counts - zero_offset) / counts_per_rad; the default
    counts_per_rad = 2^14 / (2 pi) is a 14-bit magnetic encoder. Angles use the axis convention
    of core.kinematics (pitch about the yoke's y axis, yaw about the previous link's z axis).
"""

import struct
from typing import Tuple

import canopen
from canopen.objectdictionary import datatypes

# --- CiA 301 communication -------------------------------------------------------------
NMT_COB_ID = 0x000
SYNC_COB_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
HEARTBEAT_BASE = 0x700

NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82

# Heartbeat payload byte (bit 7 is the toggle bit of node guarding, masked off).
NMT_STATE_BOOTUP = 0x00
NMT_STATE_STOPPED = 0x04
NMT_STATE_OPERATIONAL = 0x05
NMT_STATE_PRE_OPERATIONAL = 0x7F

PDO_COB_ID_INVALID = 0x80000000  # bit 31 of a PDO COB-ID: PDO disabled
TRANSMISSION_SYNC = 1  # synchronous, every SYNC

# Object indices
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
COB_ID_SYNC = 0x1005  # U32: the SYNC this device consumes
COMMUNICATION_CYCLE_PERIOD = 0x1006  # U32, us
COB_ID_EMCY = 0x1014  # U32
HEARTBEAT_PRODUCER_TIME = 0x1017  # U16, ms
IDENTITY = 0x1018  # :01 vendor id, :02 product code, :03 revision, :04 serial number (U32)
RPDO1_COMMUNICATION = 0x1400  # :01 COB-ID (U32), :02 transmission type (U8)
RPDO1_MAPPING = 0x1600  # :00 number of entries (U8), :01.. entries (U32)
TPDO1_COMMUNICATION = 0x1800  # :01 COB-ID, :02 transmission type, :03 inhibit, :05 event timer
TPDO1_MAPPING = 0x1A00

# --- CiA 402 drive profile -------------------------------------------------------------
ERROR_CODE = 0x603F  # U16: the code of the last fault (0 = none)
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION = 0x6060
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL_VALUE = 0x6064
TARGET_POSITION = 0x607A
SOFTWARE_POSITION_LIMIT = 0x607D  # :01 min, :02 max (I32)
INTERPOLATION_TIME_PERIOD = 0x60C2  # :01 value (U8), :02 index (I8)
SUPPORTED_DRIVE_MODES = 0x6502  # U32: bit (mode - 1) set for every supported mode 1..10

MODE_CSP = 8
DEVICE_TYPE_SERVO = 0x00020192  # CiA 402, servo drive
DEVICE_TYPE_ENCODER = 0x00000196  # CiA 406 style
QUICK_STOP_RAMP_THEN_DISABLED = 2
SUPPORTED_MODES_CSP = 1 << (MODE_CSP - 1)  # 0x6502 of a drive that offers CSP only
# Identity (0x1018) of the simulated devices: vendor 0 is "unassigned" in CiA's vendor list.
VENDOR_ID = 0x00000000
PRODUCT_DRIVE = 0x00000402
PRODUCT_ENCODER = 0x00000406
REVISION = 0x00010000

# Encoder module (CiA 406: position values for multi-sensor devices, ARRAY of I32)
JOINT_ANGLE = 0x6020  # :01 pitch (I32 counts), :02 yaw (I32 counts)

# Controlword commands (CiA 402 table "device control commands").
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080  # acts on the rising edge of bit 7

CW_BIT_SWITCH_ON = 0x0001
CW_BIT_ENABLE_VOLTAGE = 0x0002
CW_BIT_QUICK_STOP = 0x0004  # active low
CW_BIT_ENABLE_OPERATION = 0x0008
CW_BIT_FAULT_RESET = 0x0080

# Statusword bits.
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # active low: 0 while a quick stop is active
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT_ACTIVE = 0x0800  # the target was cut to the software position limits
SW_FOLLOWS_TARGET = 0x1000  # CSP: the drive follows the target position (bit 12)
SW_FOLLOWING_ERROR = 0x2000

NOT_READY_TO_SWITCH_ON = 'NOT READY TO SWITCH ON'
SWITCH_ON_DISABLED = 'SWITCH ON DISABLED'
READY_TO_SWITCH_ON = 'READY TO SWITCH ON'
SWITCHED_ON = 'SWITCHED ON'
OPERATION_ENABLED = 'OPERATION ENABLED'
QUICK_STOP_ACTIVE = 'QUICK STOP ACTIVE'
FAULT_REACTION_ACTIVE = 'FAULT REACTION ACTIVE'
FAULT = 'FAULT'
UNKNOWN = 'UNKNOWN'
# (Decoding a statusword and walking the states: `cia402`, on canopen's State402 table.)

# Statusword a simulated drive reports in each state (voltage and remote bits set).
STATUSWORD_OF_STATE = {
    NOT_READY_TO_SWITCH_ON: 0x0000,
    SWITCH_ON_DISABLED: 0x0040 | SW_QUICK_STOP,
    READY_TO_SWITCH_ON: 0x0021 | SW_VOLTAGE_ENABLED,
    SWITCHED_ON: 0x0023 | SW_VOLTAGE_ENABLED,
    OPERATION_ENABLED: 0x0027 | SW_VOLTAGE_ENABLED,
    QUICK_STOP_ACTIVE: 0x0007 | SW_VOLTAGE_ENABLED,
    FAULT_REACTION_ACTIVE: 0x000F | SW_VOLTAGE_ENABLED,
    FAULT: 0x0008,
}

# Goals the master walks a drive to.
GOAL_ENABLED = 'enabled'
GOAL_DISABLED = 'disabled'
GOAL_QUICK_STOP = 'quick_stop'

# PDO payloads.
DRIVE_RPDO = struct.Struct('<Hl')  # controlword, target position
DRIVE_TPDO = struct.Struct('<Hl')  # statusword, position actual value
ENCODER_TPDO = struct.Struct('<ll')  # pitch counts, yaw counts
INT32_MIN = -(2 ** 31)
INT32_MAX = 2 ** 31 - 1

DRIVE_RPDO_MAPPING = ((CONTROLWORD, 0, 16), (TARGET_POSITION, 0, 32))
DRIVE_TPDO_MAPPING = ((STATUSWORD, 0, 16), (POSITION_ACTUAL_VALUE, 0, 32))
ENCODER_TPDO_MAPPING = ((JOINT_ANGLE, 1, 32), (JOINT_ANGLE, 2, 32))


# What the master needs of a device (checked against a drive's EDS by eds_check):
# (index, subindex, data type, access the master needs ('r', 'w', 'rw'), PDO it is mapped to
# (None, 'rpdo', 'tpdo'), what the master does with it).
_U8, _U16, _U32 = datatypes.UNSIGNED8, datatypes.UNSIGNED16, datatypes.UNSIGNED32
_I8, _I16, _I32 = datatypes.INTEGER8, datatypes.INTEGER16, datatypes.INTEGER32


def _pdo_requirements(communication, mapping, entries, direction):
    return (
        (communication, 1, _U32, 'w', None, f'{direction} COB-ID (disabled while mapped)'),
        (communication, 2, _U8, 'w', None, f'{direction} transmission type'),
        (mapping, 0, _U8, 'w', None, f'{direction}: number of mapped objects'),
    ) + tuple((mapping, sub, _U32, 'w', None, f'{direction} mapping entry {sub}')
              for sub in range(1, len(entries) + 1))


DRIVE_REQUIREMENTS = (
    (HEARTBEAT_PRODUCER_TIME, 0, _U16, 'w', None, 'heartbeat_period'),
    *_pdo_requirements(RPDO1_COMMUNICATION, RPDO1_MAPPING, DRIVE_RPDO_MAPPING, 'RPDO1'),
    *_pdo_requirements(TPDO1_COMMUNICATION, TPDO1_MAPPING, DRIVE_TPDO_MAPPING, 'TPDO1'),
    (INTERPOLATION_TIME_PERIOD, 1, _U8, 'w', None, 'SYNC period: value'),
    (INTERPOLATION_TIME_PERIOD, 2, _I8, 'w', None, 'SYNC period: power of ten'),
    (QUICK_STOP_OPTION_CODE, 0, _I16, 'w', None, '2: quick stop ramp, then disabled'),
    (SOFTWARE_POSITION_LIMIT, 1, _I32, 'w', None, 'cable_travel / feed_travel minimum'),
    (SOFTWARE_POSITION_LIMIT, 2, _I32, 'w', None, 'cable_travel / feed_travel maximum'),
    (MODES_OF_OPERATION, 0, _I8, 'rw', None, 'set to 8 (CSP) and read back'),
    (CONTROLWORD, 0, _U16, 'w', 'rpdo', 'state machine, every SYNC'),
    (TARGET_POSITION, 0, _I32, 'w', 'rpdo', 'CSP setpoint, every SYNC'),
    (STATUSWORD, 0, _U16, 'r', 'tpdo', 'state, every SYNC'),
    (POSITION_ACTUAL_VALUE, 0, _I32, 'r', 'tpdo', 'cable length / feed, every SYNC'),
)
ENCODER_REQUIREMENTS = (
    (HEARTBEAT_PRODUCER_TIME, 0, _U16, 'w', None, 'heartbeat_period'),
    *_pdo_requirements(TPDO1_COMMUNICATION, TPDO1_MAPPING, ENCODER_TPDO_MAPPING, 'TPDO1'),
    (JOINT_ANGLE, 1, _I32, 'r', 'tpdo', 'pitch, every encoder_sync_divider-th SYNC'),
    (JOINT_ANGLE, 2, _I32, 'r', 'tpdo', 'yaw, every encoder_sync_divider-th SYNC'),
)


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """PDO mapping entry (U32): index << 16 | subindex << 8 | length in bits."""
    return (index << 16) | (subindex << 8) | bits


def interpolation_period(period_s: float) -> Tuple[int, int]:
    """Return 0x60C2 (value, index) for a SYNC period (s): value * 10^index s, value <= 255."""
    for index in (-3, -4, -5, -6):
        value = round(period_s / 10.0 ** index)
        if value <= 255 and abs(value * 10.0 ** index - period_s) < 1e-9 + 1e-6 * period_s:
            return value, index
    raise ValueError(f'SYNC period {period_s} s has no exact 0x60C2 representation '
                     '(value * 10^index, value 1..255)')


def clamp_int32(value: float) -> int:
    """Round to an integer within I32."""
    return max(INT32_MIN, min(INT32_MAX, int(round(value))))


# --- object dictionaries built in code (used by the master's RemoteNodes and the mock) ---
def _variable(name, index, subindex, data_type, access='rw', default=0, mappable=False,
              low=None, high=None):
    variable = canopen.objectdictionary.ODVariable(name, index, subindex)
    variable.data_type = data_type
    variable.access_type = access
    variable.default = default
    variable.pdo_mappable = mappable
    variable.min = low
    variable.max = high
    return variable


def _record(name, index, members):
    record = canopen.objectdictionary.ODRecord(name, index)
    for variable in members:
        record.add_member(variable)
    return record


def _pdo_records(od, communication, mapping, cob_id, transmission_type, entries):
    u8, u16, u32 = datatypes.UNSIGNED8, datatypes.UNSIGNED16, datatypes.UNSIGNED32
    od.add_object(_record('PDO communication parameter', communication, [
        _variable('Highest sub-index supported', communication, 0, u8, 'const', 5),
        _variable('COB-ID', communication, 1, u32, 'rw', cob_id),
        _variable('Transmission type', communication, 2, u8, 'rw', transmission_type),
        _variable('Inhibit time', communication, 3, u16, 'rw', 0),
        _variable('Event timer', communication, 5, u16, 'rw', 0),
    ]))
    members = [_variable('Number of mapped objects', mapping, 0, u8, 'rw', len(entries))]
    for sub in range(1, 9):
        default = mapping_entry(*entries[sub - 1]) if sub <= len(entries) else 0
        members.append(_variable(f'Mapped object {sub}', mapping, sub, u32, 'rw', default))
    od.add_object(_record('PDO mapping parameter', mapping, members))


def _communication_objects(od, node_id, device_type, product_code):
    u8, u32 = datatypes.UNSIGNED8, datatypes.UNSIGNED32
    od.add_object(_variable('Device type', DEVICE_TYPE, 0, u32, 'ro', device_type))
    od.add_object(_variable('Error register', ERROR_REGISTER, 0, u8, 'ro', 0, True))
    od.add_object(_variable('COB-ID SYNC', COB_ID_SYNC, 0, u32, 'rw', SYNC_COB_ID))
    od.add_object(_variable('Communication cycle period', COMMUNICATION_CYCLE_PERIOD, 0,
                            u32, 'rw', 0))
    od.add_object(_variable('COB-ID EMCY', COB_ID_EMCY, 0, u32, 'rw', EMCY_BASE + node_id))
    od.add_object(_variable('Producer heartbeat time', HEARTBEAT_PRODUCER_TIME, 0,
                            datatypes.UNSIGNED16, 'rw', 0))
    od.add_object(_record('Identity object', IDENTITY, [
        _variable('Highest sub-index supported', IDENTITY, 0, u8, 'const', 4),
        _variable('Vendor-ID', IDENTITY, 1, u32, 'ro', VENDOR_ID),
        _variable('Product code', IDENTITY, 2, u32, 'ro', product_code),
        _variable('Revision number', IDENTITY, 3, u32, 'ro', REVISION),
        _variable('Serial number', IDENTITY, 4, u32, 'ro', 0),
    ]))


def drive_dictionary(node_id: int) -> canopen.ObjectDictionary:
    """Object dictionary of a CiA 402 drive with the PDO layout above (defaults = layout)."""
    od = canopen.ObjectDictionary()
    od.node_id = node_id
    _communication_objects(od, node_id, DEVICE_TYPE_SERVO, PRODUCT_DRIVE)
    i8, i16, i32 = datatypes.INTEGER8, datatypes.INTEGER16, datatypes.INTEGER32
    u8, u16, u32 = datatypes.UNSIGNED8, datatypes.UNSIGNED16, datatypes.UNSIGNED32
    od.add_object(_variable('Error code', ERROR_CODE, 0, u16, 'ro', 0, True))
    od.add_object(_variable('Controlword', CONTROLWORD, 0, u16, 'rw', 0, True))
    od.add_object(_variable('Statusword', STATUSWORD, 0, u16, 'ro', 0, True))
    od.add_object(_variable('Quick stop option code', QUICK_STOP_OPTION_CODE, 0, i16, 'rw',
                            QUICK_STOP_RAMP_THEN_DISABLED, low=0, high=8))
    od.add_object(_variable('Modes of operation', MODES_OF_OPERATION, 0, i8, 'rw', 0, True))
    od.add_object(_variable('Modes of operation display', MODES_OF_OPERATION_DISPLAY, 0, i8,
                            'ro', 0, True))
    od.add_object(_variable('Position actual value', POSITION_ACTUAL_VALUE, 0, i32, 'ro', 0,
                            True))
    od.add_object(_variable('Target position', TARGET_POSITION, 0, i32, 'rw', 0, True))
    od.add_object(_record('Software position limit', SOFTWARE_POSITION_LIMIT, [
        _variable('Highest sub-index supported', SOFTWARE_POSITION_LIMIT, 0, u8, 'const', 2),
        _variable('Min position limit', SOFTWARE_POSITION_LIMIT, 1, i32, 'rw', INT32_MIN),
        _variable('Max position limit', SOFTWARE_POSITION_LIMIT, 2, i32, 'rw', INT32_MAX),
    ]))
    od.add_object(_record('Interpolation time period', INTERPOLATION_TIME_PERIOD, [
        _variable('Highest sub-index supported', INTERPOLATION_TIME_PERIOD, 0, u8, 'const', 2),
        _variable('Interpolation time period value', INTERPOLATION_TIME_PERIOD, 1, u8, 'rw', 1,
                  low=1),
        _variable('Interpolation time index', INTERPOLATION_TIME_PERIOD, 2, i8, 'rw', -3,
                  low=-6, high=-3),
    ]))
    od.add_object(_variable('Supported drive modes', SUPPORTED_DRIVE_MODES, 0, u32, 'ro',
                            SUPPORTED_MODES_CSP))
    _pdo_records(od, RPDO1_COMMUNICATION, RPDO1_MAPPING, RPDO1_BASE + node_id,
                 TRANSMISSION_SYNC, DRIVE_RPDO_MAPPING)
    _pdo_records(od, TPDO1_COMMUNICATION, TPDO1_MAPPING, TPDO1_BASE + node_id,
                 TRANSMISSION_SYNC, DRIVE_TPDO_MAPPING)
    return od


def encoder_dictionary(node_id: int, sync_divider: int = 1) -> canopen.ObjectDictionary:
    """Object dictionary of a joint encoder module (pitch and yaw in TPDO1)."""
    od = canopen.ObjectDictionary()
    od.node_id = node_id
    _communication_objects(od, node_id, DEVICE_TYPE_ENCODER, PRODUCT_ENCODER)
    i32, u8 = datatypes.INTEGER32, datatypes.UNSIGNED8
    angles = canopen.objectdictionary.ODArray('Position values for multi-sensor devices',
                                              JOINT_ANGLE)
    for variable in (_variable('Number of available channels', JOINT_ANGLE, 0, u8, 'ro', 2),
                     _variable('Position value 1 (pitch)', JOINT_ANGLE, 1, i32, 'ro', 0, True),
                     _variable('Position value 2 (yaw)', JOINT_ANGLE, 2, i32, 'ro', 0, True)):
        angles.add_member(variable)
    od.add_object(angles)
    _pdo_records(od, TPDO1_COMMUNICATION, TPDO1_MAPPING, TPDO1_BASE + node_id, sync_divider,
                 ENCODER_TPDO_MAPPING)
    return od


# --- bus load --------------------------------------------------------------------------
def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """
    Bits a CAN 2.0A (11-bit id) data frame occupies on the bus, interframe space included.

    44 + 8 n bits from start of frame to end of frame, plus 3 bits of interframe space; the
    34 + 8 n bits from SOF to the end of the CRC are stuffed, at worst one stuff bit per 4 bits
    after the first: floor((34 + 8 n - 1) / 4).
    """
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits
