"""
Test rigs for the CAN side: the master and the simulated robot on a python-can channel.

Two kinds, because two different things are under test:
- `SteppedRig` (most tests): the test is the SYNC producer and the clock. Each `sync()` advances
  a simulated clock by one control period, sends one SYNC frame and waits until the master has
  answered it (every drive's RPDO is on the bus). Everything the master decides (timeouts,
  setpoint samples, health) is timed by that clock, so the sequences a test sees are the same on
  a fast machine, a slow one and a busy one; only how long the test takes changes.
- `Rig`: the production set-up, python-can's periodic SYNC and the master's own clock. Used only
  where the real-time path itself is the subject, with generous bounds.

The recorder is a third Bus on the channel that keeps every frame with its arrival time (on the
rig's clock), as a CAN analyser on can0 would.
"""

import collections
import itertools
import sys
import threading
import time
import traceback

import can
from can.interfaces.virtual import VirtualBus
from ros_support import wait_for
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.drive_master import DriveMaster
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.hardware.setpoints import SetpointGenerator

_channels = itertools.count()
ANSWER_WAIT = 20.0  # s of real time a SteppedRig waits for the master to answer a SYNC


class Recorder(can.Listener):
    """Every frame on the channel, with its arrival time on `clock`."""

    def __init__(self, channel, clock=time.monotonic):
        self.bus = can.Bus(interface='virtual', channel=channel)
        self._clock = clock
        self._lock = threading.Lock()
        self.frames = []
        # Frames per COB-ID, so that count() is O(1): the stepped rig polls it every 0.5 ms
        # while it waits for an answer, and a scan of every frame so far (some 10 000 after
        # 200 SYNCs) held this lock and the GIL from the threads it waited for. Beside two
        # CPU hogs that once stalled a master's answer past 5 s.
        self._counts = collections.Counter()
        self.notifier = can.Notifier(self.bus, [self], timeout=0.1)

    def on_message_received(self, msg):
        with self._lock:
            self.frames.append((self._clock(), msg.arbitration_id, bytes(msg.data)))
            self._counts[msg.arbitration_id] += 1

    def of(self, cob_id, since=float('-inf')):
        with self._lock:
            return [(t, data) for t, c, data in self.frames if c == cob_id and t >= since]

    def count(self, cob_id):
        with self._lock:
            return self._counts[cob_id]

    def every(self):
        with self._lock:
            return list(self.frames)

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


class FlakyBus(VirtualBus):
    """A virtual bus whose send raises like a full buffer / bus-off while `failing` is set."""

    failing = False

    def send(self, msg, timeout=None):
        if self.failing:
            raise can.CanOperationError('Transmit buffer full (simulated)', 105)
        super().send(msg, timeout)


class PeriodicSendRecordingBus(VirtualBus):
    """A virtual bus that keeps every periodic send it is asked for, and the task it started."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.periodic_sends = []

    def send_periodic(self, msgs, period, *args, **kwargs):
        task = super().send_periodic(msgs, period, *args, **kwargs)
        self.periodic_sends.append((msgs, period, task))
        return task


class DeafBus(VirtualBus):
    """A virtual bus that does not hear the COB-IDs in `deaf_to` (a frame the master missed)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.deaf_to = set()

    def _recv_internal(self, timeout):
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None and msg.arbitration_id in self.deaf_to:
            return None, filtered
        return msg, filtered


class SimClock:
    """Simulated monotonic time, advanced only by the test (thread-safe reads)."""

    def __init__(self, start=1000.0):
        self._now = start

    def __call__(self):
        return self._now

    def advance(self, seconds):
        self._now += seconds


class Rig:
    """Recorder, mock robot and master on one fresh virtual channel, in real time."""

    def __init__(self, bus_class=None, clock=None, sync_producer=True, mock_overrides=None,
                 start=True, **settings):
        """
        Take settings as BusConfig does; `mock_overrides` where the robot differs.

        `start` False leaves the master unconfigured (the test walks its life cycle).
        """
        self.channel = f'test_can_{next(_channels)}'
        settings = {'interface': 'virtual', 'channel': self.channel, **settings}
        self.config = BusConfig.from_dict(settings)
        self.clock = clock or time.monotonic
        self.recorder = Recorder(self.channel, self.clock)
        self.mock = MockRobot(BusConfig.from_dict({**settings, **(mock_overrides or {})}))
        self.mock.start()
        self.bus = (bus_class or VirtualBus)(channel=self.channel)
        self.generator = SetpointGenerator(self.config)
        self.master = DriveMaster(self.config, self.generator, bus=self.bus, clock=self.clock,
                                  sync_producer=sync_producer)
        if start:
            self.master.start()

    def enabled(self):
        return self.master.snapshot().motion_allowed

    def close(self):
        self.master.stop()
        self.mock.stop()
        self.bus.shutdown()
        self.recorder.close()


class SteppedRig(Rig):
    """
    A rig whose SYNCs and clock the test steps (see the module docstring).

    Steps are never faster than real time: the simulated devices send their heartbeats from a
    thread on the wall clock, so simulated time running ahead of it would look like lost
    heartbeats. Slower than real time (a slow or busy machine) only spaces them closer.
    """

    def __init__(self, start=True, **settings):
        self.sim = SimClock()
        super().__init__(clock=self.sim, sync_producer=False, start=start, **settings)
        self.period = self.config.control_period
        self._sync_bus = VirtualBus(channel=self.channel)
        self._pace = time.monotonic()
        self._answer = self.config.drives[-1].rpdo_cob_id  # the master sends it last
        self.steps = 0

    def sync(self, count=1, answered=True):
        """
        Advance the clock one period and send one SYNC, `count` times.

        With `answered` each SYNC waits for the master's answer (one RPDO per drive, the last
        one in drive order) before the next; False when no answer can come.
        """
        for _ in range(count):
            self._pace = max(self._pace + self.period, time.monotonic())
            delay = self._pace - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            before = self.recorder.count(self._answer)
            self.sim.advance(self.period)
            self.steps += 1
            self._sync_bus.send(can.Message(arbitration_id=ol.SYNC_COB_ID, data=b'',
                                            is_extended_id=False))
            if answered:
                # Real time only bounds how long a test waits: a fresh-clone suite beside two
                # CPU hogs once waited past 5 s for an answer (not reproduced in isolation).
                # Failing then says who did not answer.
                try:
                    wait_for(lambda: self.recorder.count(self._answer) > before, ANSWER_WAIT,
                             interval=0.0005, what=f'the master to answer SYNC {self.steps}')
                except AssertionError as error:
                    raise AssertionError(f'{error}\n{self._unanswered()}') from None

    def _unanswered(self):
        """Say who did not answer a SYNC: the drives (their TPDOs) or the master, and where."""
        pacer = self.master._pacer
        tpdos = {d.name: self.recorder.count(d.tpdo_cob_id) for d in self.config.drives}
        frames = {}
        for thread in threading.enumerate():
            frame = sys._current_frames().get(thread.ident)
            if thread is not threading.current_thread() and frame is not None:
                frames[thread.name] = ''.join(traceback.format_stack(frame, limit=5))
        snapshot = self.master.snapshot()
        stacks = '\n'.join(f'--- {name}\n{stack}' for name, stack in frames.items())
        return (f'SYNCs sent {self.recorder.count(ol.SYNC_COB_ID)}; TPDOs per drive (fewest, '
                f'most) {min(tpdos.values())}, {max(tpdos.values())}; pacing drive '
                f'{pacer.pacing}, answers counted {pacer.answered}, handled {pacer._handled}; '
                f'master cycles {self.master.cycles}, motion allowed {snapshot.motion_allowed}, '
                f'hold {snapshot.hold_reason!r}\n{stacks}')

    def sync_until(self, predicate, max_syncs, what):
        """SYNC until `predicate()` is true; fail after `max_syncs`; return the SYNCs taken."""
        for taken in range(max_syncs + 1):
            if predicate():
                return taken
            self.sync()
        raise AssertionError(f'{what}: not after {max_syncs} SYNCs '
                             f'({max_syncs * self.period:.2f} s of simulated time)')

    def enable(self, max_syncs=20):
        self.master.enable(True)
        return self.sync_until(self.enabled, max_syncs, 'all drives enabled')

    def close(self):
        super().close()
        self._sync_bus.shutdown()
