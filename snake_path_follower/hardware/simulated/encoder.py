"""
A simulated joint encoder module: a CiA 301 device with the pitch and yaw of one joint.

The angles are counts in the manufacturer-specific object 0x2100:01 (pitch) and :02 (yaw),
sampled at the SYNC and sent in TPDO1 by its transmission type (N: every Nth SYNC). The CiA
406 encoder profile is followed where it fits one measured quantity per object (device type
0x196, counts as signed 32-bit values); its position object 0x6004 holds one channel per
device, while this module has two, so the angles stay in the manufacturer area.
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
