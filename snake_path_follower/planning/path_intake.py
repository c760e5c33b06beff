"""
The planner's paths are worked on in a thread of their own, newest first.

Joining a path, resampling it and the dry run of the whole of it (core/preview.py) take from a
millisecond to a few hundred. That work must not run in an executor callback:
- a single-threaded executor would hold every step timer behind it;
- rclpy's MultiThreadedExecutor, while a callback of a mutually exclusive group runs and
  another entity of that group is ready (the second delivery of a latched path, the next
  timer tick), rebuilds its wait set in a busy loop. That loop holds the GIL and slows
  everything else in the process. Measured: a 0.07 s preview took 3 to 20 s in the node and
  the 100 Hz steps came at 5 to 9 Hz.

So the path callback only reads the message and offers the points here. A nav_msgs/Path is a
whole path, so only the newest one counts. A path that is still waiting when a newer one
arrives is *superseded*: it is counted, never worked on. The preview of the path being worked
on polls `newer_waiting()` and stops early.
"""

import threading
from typing import Any, Callable


class PathIntake:
    """One worker thread that calls `work(item)` for the newest item offered."""

    def __init__(self, work: Callable[[Any], None], on_error: Callable[[Exception], None],
                 name: str = 'path_intake') -> None:
        """
        work(item): the work on one path (must not block forever).

        on_error(error): called with an exception `work` raised (its `__traceback__` says
        where, for the log). The thread goes on with the next path, so a bad path never stops
        the node.
        """
        self._work = work
        self._on_error = on_error
        self._condition = threading.Condition()
        self._pending = None
        self._busy = False
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def offer(self, item: Any) -> bool:
        """Queue `item`; return True if it replaced a waiting item (that one is dropped)."""
        with self._condition:
            replaced = self._pending is not None
            self._pending = item
            self._condition.notify()
        return replaced

    def newer_waiting(self) -> bool:
        """Return True while an item waits: the one in work is already out of date."""
        return self._pending is not None

    def idle(self) -> bool:
        """Return True when nothing waits and nothing is being worked on."""
        with self._condition:
            return self._pending is None and not self._busy

    def stop(self, timeout: float = 2.0) -> None:
        """End the thread after the item in work (a waiting one is dropped)."""
        with self._condition:
            self._stopped = True
            self._pending = None
            self._condition.notify()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _run(self):
        while True:
            with self._condition:
                while self._pending is None and not self._stopped:
                    self._condition.wait()
                if self._stopped:
                    return
                item, self._pending = self._pending, None
                self._busy = True
            try:
                self._work(item)
            except Exception as error:  # noqa: B902 - the intake outlives any bad path
                self._on_error(error)
            finally:
                with self._condition:
                    self._busy = False
