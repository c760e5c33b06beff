"""
The CAN master's every workaround for what the pinned canopen (2.4.1) and python-can (4.6.1) lack.

The master uses canopen through its public API for NMT (`NmtMaster.send_command`), heartbeats
(`NmtMaster.add_heartbeat_callback`, with the frame's time from `NmtMaster.timestamp`), EMCYs
(`EmcyConsumer.add_callback`), SDO and PDO configuration (`PdoMap.clear / add_variable / save`).
What it needs beyond that is here, one function per gap, each with its reason:

- `save_pdo`: `PdoMap.save()` also subscribes canopen's PDO decoding (`PdoMap.on_message`) to
  the PDO's COB-ID. The master decodes its 19 drive and 6 encoder TPDOs per SYNC itself, by
  `struct` on the raw frame (issue #13: canopen's per-frame decoding costs too much CPU at
  2000+ frames/s), so the subscription is taken back at once by `Network.unsubscribe`.
- `start_sync`: canopen's `SyncProducer` runs python-can's periodic send inside a task of its
  own (`PeriodicMessageTask`) that offers no way to keep sending after a send error: the
  python-can thread ends at the first one (bus off, full transmit queue) unless its task has
  an `on_error`, which python-can's `BusABC.send_periodic` takes no argument for. So the
  SYNC is python-can's periodic send started directly, and `on_error` is set on the task it
  returns (a public attribute of `ThreadBasedCyclicSendTask`; tasks that the kernel runs, as
  SocketCAN's BCM, have none and need none). Its traceback logging of each counted error is
  filtered (`_QuietCyclicSendErrors`).
- `sync_stopped`: python-can's thread-based task says `stopped`; other tasks do not (no ABC
  attribute), so it is read with a default.
- `on_emcy`: `EmcyConsumer` appends every EMCY to its `log` (and the active ones to `active`)
  for as long as the node lives, and a master runs for days; the master keeps its own state
  of each node's error, so the lists are emptied (`EmcyConsumer.reset`) after each callback.
"""

import logging
from typing import Callable

import can
from canopen.emcy import EmcyConsumer, EmcyError
from canopen.pdo.base import PdoMap


class _QuietCyclicSendErrors(logging.Filter):
    """Drop python-can's traceback of a failed periodic send the master counts itself."""

    def filter(self, record: logging.LogRecord) -> bool:  # noqa: A003 - Filter's own name
        return not (record.exc_info and isinstance(record.exc_info[1], can.CanError)
                    or isinstance(record.msg, can.CanError))


def _quiet_cyclic_send_errors() -> None:
    """Install the filter on python-can's periodic-send logger (once per process)."""
    logger = logging.getLogger('can.bcm')
    if not any(isinstance(f, _QuietCyclicSendErrors) for f in logger.filters):
        logger.addFilter(_QuietCyclicSendErrors())


def save_pdo(pdo: PdoMap) -> None:
    """Write the PDO's configuration by SDO (canopen's save), leaving its frames undecoded."""
    pdo.save()
    if pdo.enabled and pdo.cob_id is not None:
        pdo.pdo_node.network.unsubscribe(pdo.cob_id, pdo.on_message)


def start_sync(bus: can.BusABC, cob_id: int, period: float,
               on_error: Callable[[Exception], bool]) -> can.broadcastmanager.CyclicSendTaskABC:
    """Start the SYNC on python-can's periodic send; send errors go to `on_error`."""
    message = can.Message(arbitration_id=cob_id, data=b'', is_extended_id=False)
    task = bus.send_periodic(message, period)
    if hasattr(task, 'on_error'):
        task.on_error = on_error
        _quiet_cyclic_send_errors()
    return task


def sync_stopped(task: can.broadcastmanager.CyclicSendTaskABC) -> bool:
    """Say whether a periodic send ended by itself (where the task can tell)."""
    return bool(getattr(task, 'stopped', False))


def on_emcy(consumer: EmcyConsumer, callback: Callable[[EmcyError], None]) -> None:
    """Call `callback(entry)` for every EMCY `consumer` takes, keeping none of them."""
    def take(entry: EmcyError) -> None:
        callback(entry)
        consumer.reset()
    consumer.add_callback(take)
