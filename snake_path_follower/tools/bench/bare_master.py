"""
The bridge's CAN traffic with nothing else: a calibration of what the bus itself costs.

    python -m snake_path_follower.tools.bench.bare_master --port P --seconds S

Against a running mock_robot on udp_multicast (config/mock.yaml's group, port P), it does on
the wire what the bridge's master does every control period and no more: python-can's
periodic SYNC every 10 ms and, on each answer of the feed drive, one RPDO to every drive
(plain struct-packed python-can messages; no canopen, no setpoints, no ROS). It prints the
share of one core this process used over S seconds; the bench subtracts nothing, it shows this
beside the bridge's own figure, so a reader can tell the transport's cost from the bridge's.
"""

import argparse
import os
import struct
import threading
import time

import can
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.can_bus import master_filters, open_bus


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--group', default='239.74.163.2')
    parser.add_argument('--port', type=int, required=True)
    parser.add_argument('--seconds', type=float, default=10.0)
    args = parser.parse_args(argv)
    config = BusConfig.from_dict({'interface': 'udp_multicast', 'channel': args.group,
                                  'udp_port': args.port})
    bus = open_bus(config.interface, config.channel, config.bitrate, config.udp_port)
    bus.set_filters(master_filters(config))
    pacing = config.drives[-1].tpdo_cob_id
    frames = [can.Message(arbitration_id=d.rpdo_cob_id, is_extended_id=False,
                          data=ol.DRIVE_RPDO.pack(ol.CW_SHUTDOWN, 0)) for d in config.drives]
    answered = threading.Event()

    class Answer(can.Listener):
        def on_message_received(self, msg):
            if msg.arbitration_id == pacing:
                struct.unpack_from('<Hl', msg.data)
                answered.set()

    notifier = can.Notifier(bus, [Answer()], timeout=0.1)
    bus.send(can.Message(arbitration_id=ol.NMT_COB_ID, data=bytes([ol.NMT_START, 0]),
                         is_extended_id=False))
    sync = bus.send_periodic(can.Message(arbitration_id=ol.SYNC_COB_ID, data=b'',
                                         is_extended_id=False), config.control_period)
    stop = time.monotonic() + args.seconds + 1.0
    measured = None
    cycles = 0
    while time.monotonic() < stop:
        if not answered.wait(0.1):
            continue
        answered.clear()
        for frame in frames:
            bus.send(frame)
        cycles += 1
        if measured is None and time.monotonic() > stop - args.seconds:
            measured = (os.times(), time.monotonic(), cycles)
    end = os.times(), time.monotonic(), cycles
    sync.stop()
    notifier.stop()
    bus.shutdown()
    if measured is None:
        print('nan 0')
        return 1
    cpu = (end[0].user + end[0].system) - (measured[0].user + measured[0].system)
    elapsed = end[1] - measured[1]
    print(f'{100.0 * cpu / elapsed:.2f} {(end[2] - measured[2]) / elapsed:.1f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
