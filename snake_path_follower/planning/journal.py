"""
The planner's journal: what it needs to recover after a crash, in one file (no ROS).

Written before every command that changes the pose and after every change of state, by
writing a temporary file beside it, fsync, rename over the journal, fsync of the folder: a
kill at any instant leaves either the previous or the new journal, whole. The file is JSON:

    {"format": "snake_path_follower planner journal", "version": 1,
     "robot": <RobotDescription.fingerprint()>, "sha256": <of the payload's JSON>,
     "payload": {"state", "resume_state", "stop_reason", "feed", "pitch", "yaw",
                 "tip_arc_length", "path": [[x, y, z], ...] or null, "planning": {...}}}

`read` refuses (JournalError with the reason) a file that is not such a journal (truncated,
corrupt, another format or version: "corrupt"), and one written for another robot
description or other planning parameters ("foreign"). What the planner does with a journal
is in nodes/planner_robot.py; the operator's procedure in the README.
"""

import hashlib
import json
import os

FORMAT = 'snake_path_follower planner journal'
VERSION = 1
FILE_NAME = '{node}_journal.json'


class JournalError(ValueError):
    """A journal that cannot be used; the message says why."""


def default_path(node_name, environ=None):
    """$ROS_HOME/snake_path_follower/<node>_journal.json ($ROS_HOME defaults to ~/.ros)."""
    environ = os.environ if environ is None else environ
    home = environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return os.path.join(home, 'snake_path_follower', FILE_NAME.format(node=node_name))


def _digest(payload):
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def encode(payload, robot_fingerprint):
    """Return the journal's bytes for `payload` (plain JSON values)."""
    document = {'format': FORMAT, 'version': VERSION, 'robot': robot_fingerprint,
                'sha256': _digest(payload), 'payload': payload}
    # No trailing newline: a file cut short anywhere is not valid JSON.
    return json.dumps(document, sort_keys=True).encode()


def decode(data, robot_fingerprint):
    """Return the payload of a journal's bytes; JournalError says why it cannot be used."""
    try:
        document = json.loads(data.decode('utf-8'))
    except (UnicodeDecodeError, ValueError) as error:
        raise JournalError(f'corrupt journal (not complete JSON: {error}); it may have been '
                           'cut short or overwritten') from None
    if not isinstance(document, dict) or document.get('format') != FORMAT:
        raise JournalError(f'not a planner journal (format {document.get("format")!r})'
                           if isinstance(document, dict) else 'not a planner journal')
    if document.get('version') != VERSION:
        raise JournalError(f'journal version {document.get("version")!r}, this planner reads '
                           f'version {VERSION}')
    payload = document.get('payload')
    if not isinstance(payload, dict) or document.get('sha256') != _digest(payload):
        raise JournalError('corrupt journal: its checksum does not match its contents')
    if document.get('robot') != robot_fingerprint:
        raise JournalError(
            f'foreign journal: written for another robot description (fingerprint '
            f'{document.get("robot")}, this planner runs {robot_fingerprint})')
    return payload


class Journal:
    """One journal file: atomic writes, checked reads."""

    def __init__(self, path, robot_fingerprint):
        """path: the journal file (its folder is created on the first write)."""
        self.path = os.path.abspath(path)
        self.fingerprint = robot_fingerprint
        self.writes = 0

    def write(self, payload):
        """Replace the journal by `payload`, atomically and durably."""
        folder = os.path.dirname(self.path)
        os.makedirs(folder, exist_ok=True)
        temporary = f'{self.path}.{os.getpid()}.tmp'
        with open(temporary, 'wb') as stream:
            stream.write(encode(payload, self.fingerprint))
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, self.path)
        # The rename itself is durable only once the folder is on disk.
        descriptor = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)
        self.writes += 1

    def exists(self):
        return os.path.exists(self.path)

    def read(self):
        """Return the payload; JournalError with the reason (also for an unreadable file)."""
        try:
            with open(self.path, 'rb') as stream:
                data = stream.read()
        except OSError as error:
            raise JournalError(f'journal cannot be read: {error}') from None
        return decode(data, self.fingerprint)

    def set_aside(self, suffix='.refused'):
        """Keep a refused journal for inspection (renamed), so that nothing is lost."""
        target = self.path + suffix
        os.replace(self.path, target)
        return target
