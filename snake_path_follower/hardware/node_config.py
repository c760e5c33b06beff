"""
SDO configuration of one node by canopen's public API: heartbeat, PDO mapping, CSP (no ROS).

What `DriveMaster.configure` writes to every drive and encoder module, and again to a node that
booted after it was configured. PDOs are mapped with canopen's `PdoMap` (`clear`,
`add_variable`, `save`: COB-ID disabled, transmission type, mapping, COB-ID enabled, the CiA 301
order); `canopen_adapter.save_pdo` keeps canopen from decoding the PDO's frames.
"""

from typing import Iterable, Tuple

import canopen
from canopen.pdo.base import PdoMap

from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig, DriveConfig, EncoderConfig
from snake_path_follower.hardware.canopen_adapter import save_pdo


def map_pdo(pdo: PdoMap, cob_id: int, transmission_type: int,
            entries: Iterable[Tuple[int, int, int]]) -> None:
    """Map `entries` ((index, subindex, bits), in order) into `pdo` and enable it by SDO."""
    pdo.clear()
    for index, subindex, bits in entries:
        pdo.add_variable(index, subindex, bits)
    pdo.cob_id = cob_id
    pdo.trans_type = transmission_type
    pdo.enabled = True
    save_pdo(pdo)


def configure_drive(node: canopen.RemoteNode, drive: DriveConfig, config: BusConfig) -> None:
    """
    Configure a CiA 402 drive: target at its position, heartbeat, PDOs, quick stop, CSP.

    Raises canopen.SdoCommunicationError also when the drive does not keep the CSP mode.
    """
    sdo = node.sdo
    # A drive that a master left OPERATION ENABLED (one SIGKILLed mid-motion) still holds
    # that master's last target, ahead of where it lags, and would go on towards it at the
    # first SYNC, before this master's first RPDO acts: make it the drive's own position.
    # Only this master's commands move a drive.
    sdo[ol.TARGET_POSITION].raw = sdo[ol.POSITION_ACTUAL_VALUE].raw
    sdo[ol.HEARTBEAT_PRODUCER_TIME].raw = int(round(config.heartbeat_period * 1000))
    map_pdo(node.rpdo[1], drive.rpdo_cob_id, ol.TRANSMISSION_SYNC, ol.DRIVE_RPDO_MAPPING)
    map_pdo(node.tpdo[1], drive.tpdo_cob_id, ol.TRANSMISSION_SYNC, ol.DRIVE_TPDO_MAPPING)
    value, index = ol.interpolation_period(config.control_period)
    sdo[ol.INTERPOLATION_TIME_PERIOD][1].raw = value
    sdo[ol.INTERPOLATION_TIME_PERIOD][2].raw = index
    sdo[ol.QUICK_STOP_OPTION_CODE].raw = ol.QUICK_STOP_RAMP_THEN_DISABLED
    sdo[ol.SOFTWARE_POSITION_LIMIT][1].raw = drive.min_counts
    sdo[ol.SOFTWARE_POSITION_LIMIT][2].raw = drive.max_counts
    sdo[ol.MODES_OF_OPERATION].raw = ol.MODE_CSP
    mode = sdo[ol.MODES_OF_OPERATION].raw  # read back: a drive may refuse the mode
    if mode != ol.MODE_CSP:
        raise canopen.SdoCommunicationError(f'drive keeps mode {mode}, not CSP (8)')


def configure_encoder(node: canopen.RemoteNode, encoder: EncoderConfig,
                      config: BusConfig) -> None:
    """Configure a joint encoder module: heartbeat, TPDO1 every encoder_sync_divider SYNCs."""
    node.sdo[ol.HEARTBEAT_PRODUCER_TIME].raw = int(round(config.heartbeat_period * 1000))
    map_pdo(node.tpdo[1], encoder.tpdo_cob_id, int(config.encoder_sync_divider),
            ol.ENCODER_TPDO_MAPPING)
