"""The planner's path thread: the newest path is worked on, older waiting ones are dropped."""

import threading

from ros_support import wait_for
from snake_path_follower.planning.path_intake import PathIntake


class Worker:
    """A work function that holds each item until the test lets it go."""

    def __init__(self):
        self.started = []
        self.done = []
        self.release = threading.Event()
        self.errors = []

    def work(self, item):
        self.started.append(item)
        if item == 'bad':
            raise ValueError('a bad path')
        self.release.wait(10.0)
        self.release.clear()
        self.done.append(item)


def test_a_path_offered_while_one_is_in_work_waits_and_the_newest_supersedes_it():
    worker = Worker()
    intake = PathIntake(worker.work, worker.errors.append)
    try:
        assert intake.offer('first') is False
        wait_for(lambda: worker.started == ['first'], 5.0, what='first path in work')
        assert not intake.newer_waiting() and not intake.idle()
        assert intake.offer('second') is False
        assert intake.newer_waiting()  # what a preview of 'first' polls to stop early
        assert intake.offer('third') is True  # 'second' never started: superseded
        worker.release.set()
        wait_for(lambda: worker.started == ['first', 'third'], 5.0, what='third in work')
        worker.release.set()
        wait_for(intake.idle, 5.0, what='intake idle')
        assert worker.done == ['first', 'third'] and worker.errors == []
    finally:
        worker.release.set()
        intake.stop()


def test_an_error_in_the_work_is_reported_and_the_next_path_is_still_taken():
    worker = Worker()
    intake = PathIntake(worker.work, worker.errors.append)
    try:
        intake.offer('bad')
        wait_for(lambda: worker.errors, 5.0, what='the error reported')
        assert isinstance(worker.errors[0], ValueError)
        worker.release.set()
        intake.offer('good')
        wait_for(lambda: worker.done == ['good'], 5.0, what='the next path worked on')
    finally:
        worker.release.set()
        intake.stop()


def test_stop_ends_the_thread_and_drops_a_waiting_path():
    worker = Worker()
    intake = PathIntake(worker.work, worker.errors.append, name='intake_under_test')
    intake.offer('first')
    wait_for(lambda: worker.started, 5.0, what='first path in work')
    intake.offer('waiting')

    def release_once_dropped():  # after stop() has dropped 'waiting', so it is never taken
        wait_for(lambda: not intake.newer_waiting(), 5.0, what='waiting path dropped')
        worker.release.set()

    threading.Thread(target=release_once_dropped, daemon=True).start()
    intake.stop(timeout=10.0)
    assert not any(t.name == 'intake_under_test' for t in threading.enumerate())
    assert worker.started == ['first']
