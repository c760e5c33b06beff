"""
CAN traces: every frame a bus sends and receives, written by python-can's own loggers.

`TracedBus` wraps any python-can bus (socketcan, virtual, udp_multicast): what it receives
and what is sent through it go, in order and with their direction, to `can.Logger`, which
picks the format from the file name: `.log` is candump's (`candump -l`, readable by
`canplayer` and can-utils' `log2asc`), `.asc` Vector ASCII, `.blf` Vector binary logging.
python-can's tools read all three back (`python -m can.player trace.log`, `can.LogReader`).

Periodic frames (SYNC) go through python-can's thread-based periodic sender while tracing,
so that they are in the trace: on SocketCAN the kernel's broadcast manager would send them
past this bus, unseen. Tracing is for diagnosis; leave it off for the kernel-timed SYNC.
"""

import os
import threading
import time
from typing import Any, Optional, Set, Type

import can
from snake_path_follower.hardware.can_bus import open_bus

# The formats this package documents; can.Logger knows a few more (.csv, .trc, .mf4, ...).
TRACE_FORMATS = ('.log', '.asc', '.blf')


def check_trace_file(filename: str, error: Type[Exception] = ValueError) -> None:
    """Raise `error` unless `filename` has a trace format's suffix and a folder to go in."""
    suffix = os.path.splitext(filename)[1].lower()
    if suffix not in TRACE_FORMATS:
        raise error(f'CAN trace {filename!r}: the name must end in '
                    f'{", ".join(TRACE_FORMATS)} (candump log, Vector ASC, Vector BLF)')
    folder = os.path.dirname(os.path.abspath(filename))
    if not os.path.isdir(folder):
        raise error(f'CAN trace {filename!r}: folder {folder} does not exist')


class TracedBus(can.BusABC):
    """A python-can bus that writes every frame through it to a python-can logger."""

    def __init__(self, bus: can.BusABC, filename: str) -> None:
        """Trace `bus` (which this object owns from now on) into `filename`."""
        check_trace_file(filename)
        self.bus = bus
        self.filename = filename
        self._writer: Optional[can.Listener] = can.Logger(filename)
        self._write_lock = threading.Lock()
        self._sent_ids: Set[int] = set()
        self.frames = 0
        super().__init__(channel=getattr(bus, 'channel_info', 'traced'))
        self.channel_info = f'traced {getattr(bus, "channel_info", "bus")}'

    def _trace(self, msg):
        with self._write_lock:
            if self._writer is not None:
                self._writer.on_message_received(msg)
                self.frames += 1

    def _recv_internal(self, timeout):
        msg = self.bus.recv(timeout)
        # udp_multicast hands every frame back to its sender. In CANopen each COB-ID has one
        # producer, so a frame with an id this bus sent is its own echo: traced once, as sent.
        if msg is not None and msg.arbitration_id not in self._sent_ids:
            self._trace(msg)
        # The filters (set_filters) stay on this bus, not the wrapped one, so that the trace
        # has every frame; BusABC.recv applies them to what goes on to the reader.
        return msg, False

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        """Send through the wrapped bus, then trace the frame as sent now (direction Tx)."""
        self._sent_ids.add(msg.arbitration_id)  # before sending: its echo may come at once
        self.bus.send(msg, timeout)
        self._trace(can.Message(
            timestamp=time.time(), arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data, is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch, is_rx=False, channel=msg.channel))

    def shutdown(self) -> None:
        """Stop periodic sends, close the wrapped bus, then complete the trace file."""
        super().shutdown()
        self.bus.shutdown()
        with self._write_lock:
            writer, self._writer = self._writer, None
        if writer is not None:
            writer.stop()


def open_traced_bus(config: Any, filename: str) -> 'TracedBus':
    """Open the bus of a BusConfig as DriveMaster would (can_bus.open_bus), traced."""
    check_trace_file(filename)
    return TracedBus(open_bus(config.interface, config.channel, config.bitrate,
                              config.udp_port), filename)
