"""
Opening the python-can bus from the configuration: the one place interface options live.

The master and the simulated robot open their bus here, so the code that runs on the robot
(`socketcan`, `can0`) is the code that runs in mock mode; only the configuration differs:
- `socketcan`: the kernel's CAN driver (the robot); the bit rate is set with `ip link`;
- `udp_multicast`: CAN frames as UDP multicast datagrams, between processes on one machine or
  across a LAN (the simulated robot in a process of its own); the channel is the multicast
  group, `udp_port` the port. Linux delivers a port's datagrams of every joined group to every
  socket bound to that port, so two simulations beside each other need different ports, not
  only different groups;
- `virtual`: python-can's in-process bus (unit tests of the protocol).
"""

import socket
from typing import Any, Dict

import can

from snake_path_follower.hardware import object_layout as ol

# One 11-bit function code (the COB-ID's top 4 bits) and all 127 node ids under it.
_FUNCTION = 0x780


def _range(base):
    return {'can_id': base, 'can_mask': _FUNCTION, 'extended': False}


def _exactly(cob_id):
    return {'can_id': cob_id, 'can_mask': 0x7FF, 'extended': False}


def master_filters(config: Any) -> list:
    """
    Return the frames the master consumes: drive and encoder TPDOs, EMCY, SDO, heartbeats.

    As python-can filters: kernel filters on SocketCAN. They also keep the master from seeing
    its own frames where the bus echoes them (udp_multicast loops every datagram back to its
    sender), so it spends no time on the half of the traffic it sent itself.
    """
    tpdo = {c & _FUNCTION for c in [d.tpdo_cob_id for d in config.drives]
            + [e.tpdo_cob_id for e in config.encoders]}
    return [_range(base) for base in sorted(tpdo | {ol.EMCY_BASE, ol.SDO_TX_BASE,
                                                    ol.HEARTBEAT_BASE})]


def device_filters(config: Any) -> list:
    """Return the frames the simulated devices consume: NMT, SYNC, RPDOs, SDO requests."""
    rpdo = {d.rpdo_cob_id & _FUNCTION for d in config.drives}
    return [_exactly(ol.NMT_COB_ID), _exactly(ol.SYNC_COB_ID)] + [
        _range(base) for base in sorted(rpdo | {ol.SDO_RX_BASE})]


RECEIVE_BUFFER = 4 << 20  # bytes of socket receive buffer: a second of frames at 1 Mbit/s


def enlarge_receive_buffer(bus: can.BusABC) -> None:
    """
    Give the bus socket room for the frames of a receive thread that falls behind.

    A default socket buffer (about 200 kB) holds some 0.1 s of this bus's frames; when the
    receive thread of a loaded machine is late by more, the kernel drops frames: a dropped
    heartbeat is a stale node that was not, a dropped SYNC a simulated drive that does not
    answer. The kernel caps the size at net.core.rmem_max. A bus without a socket (virtual)
    is left as it is.
    """
    sockets = [getattr(bus, 'socket', None),  # socketcan
               getattr(getattr(bus, '_multicast', None), '_socket', None)]  # udp_multicast
    for sock in sockets:
        if sock is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
            except (OSError, AttributeError):
                pass


def open_bus(interface: str, channel: str, bitrate: int, udp_port: int) -> can.BusABC:
    """Return a python-can Bus (receive buffer enlarged); raise CanInitializationError why."""
    options: Dict[str, Any] = {}
    if interface == 'udp_multicast':
        options['port'] = int(udp_port)
        options['fd'] = False  # classic CAN frames only, as on the robot's bus
    elif interface != 'virtual':
        options['bitrate'] = int(bitrate)
    try:
        bus = can.Bus(interface=interface, channel=channel, **options)
    except (OSError, ImportError, RuntimeError, can.CanError) as error:
        raise can.CanInitializationError(
            f'cannot open {interface} channel {channel!r}: {error}') from error
    enlarge_receive_buffer(bus)
    return bus
