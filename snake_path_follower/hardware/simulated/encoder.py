"""
A simulated joint encoder module: a CiA 301 device with the pitch and yaw of one joint.

The angles are counts in CiA 406's position values of a multi-sensor device, 0x6020:01 (pitch)
and :02 (yaw), sampled at the SYNC and sent in TPDO1 by its transmission type (N: every Nth
SYNC); device type 0x196 (CiA 406). Of the rest of CiA 406 (operating parameters 0x6000,
preset, diagnostics 0x65xx) nothing is offered: the bridge uses none of it.
"""

from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.simulated.device import SimulatedDevice


class EncoderModule(SimulatedDevice):
    """Joint encoder module; `silent` stops its TPDOs (fault injection), heartbeat goes on."""

    def __init__(self, node_id, object_dictionary, lock):
        super().__init__(node_id, object_dictionary, lock)
        self.silent = False

    def set_angles(self, pitch_counts, yaw_counts):
        self.store(ol.JOINT_ANGLE, 1, ol.clamp_int32(pitch_counts))
        self.store(ol.JOINT_ANGLE, 2, ol.clamp_int32(yaw_counts))

    def tpdos_due(self):
        due = super().tpdos_due()
        return [] if self.silent else due
