"""
Node health of the CAN master: what each node's frames say, and whether it is ok, stale or faulted.

Pure bookkeeping with an injected clock: no bus, no threads, no lock of its own. The master feeds
it from canopen's consumers (heartbeats by `NmtMaster.add_heartbeat_callback`, EMCYs by
`EmcyConsumer.add_callback`) and from its own TPDO decoding, and calls every method under the
master's state lock (see the master's lock order).

Staleness is judged on the bus's own time: every frame carries its receive timestamp (the
kernel's on SocketCAN), and a node's heartbeat is lost when the newest frame received from
anyone is more than the timeout younger than the node's last one. TPDOs answer SYNCs, so they
are judged in SYNCs: a node's TPDO is missing when the pacing drive has answered more SYNCs
since than the timeout holds periods (a SYNC sender that falls behind delays all answers alike
and trips nothing). A receive thread that a loaded machine holds back delays every frame alike
and trips nothing; a real silence of one node among the others shows at the timeout. Silence
of the whole bus shows once the master's clock is `BUS_SILENCE` past the newest frame.
"""

from dataclasses import dataclass
import time
from typing import Callable, List, Optional, Tuple

from snake_path_follower.hardware import cia402, object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig

OK, WARN, ERROR = 0, 1, 2
BUS_SILENCE = 0.5  # s without any frame at all (by the master's clock): every node is stale
LATE_CYCLE = 2.5  # control periods between two judgements that make the second one late


@dataclass
class NodeStatus:
    """What the master knows of one node (drive or encoder)."""

    name: str
    node_id: int
    kind: str
    configured: bool = False
    config_error: str = ''
    boots: int = 0  # boot-up messages seen: each one undoes the SDO configuration
    statusword: Optional[int] = None
    position: Optional[int] = None
    previous_position: Optional[int] = None
    pdo_time: Optional[float] = None
    pdo_answer: Optional[int] = None  # SYNCs answered by the pacing drive at its last TPDO
    previous_pdo_time: Optional[float] = None
    heartbeat_time: Optional[float] = None
    nmt_state: Optional[int] = None
    emcy_code: int = 0
    emcy_time: Optional[float] = None
    pitch: Optional[int] = None
    yaw: Optional[int] = None
    previous_pitch: Optional[int] = None
    previous_yaw: Optional[int] = None
    health: str = 'stale'
    level: int = ERROR
    message: str = 'no data yet'


Event = Tuple[NodeStatus, str, str]  # (node, health, message) of one judgement


class NodeHealth:
    """Every node's status and the frame times it is judged by (not thread-safe: see module)."""

    def __init__(self, config: BusConfig, clock: Callable[[], float] = time.monotonic,
                 bus_time: bool = True) -> None:
        """
        Start with every node unheard of.

        `bus_time`: frames are timed by their receive timestamps (the master on the real
        clock); False times them as they are seen (a test's simulated clock).
        """
        self.config = config
        self._clock = clock
        self._bus_time = bus_time
        self.drives = [NodeStatus(d.name, d.node_id, 'drive') for d in config.drives]
        self.encoders = [NodeStatus(e.name, e.node_id, 'encoder') for e in config.encoders]
        self.newest_frame: Optional[float] = None
        self.newest_seen: Optional[float] = None
        self.largest_receive_delay = 0.0  # s, frame receive time to its processing
        self.largest_frame_gap = 0.0  # s, between a node's consecutive heartbeats (bus time)
        self.late_cycles = 0
        self._last_cycle: Optional[float] = None

    @property
    def nodes(self) -> List[NodeStatus]:
        """Return every node, drives first."""
        return self.drives + self.encoders

    def resume(self) -> None:
        """Forget the last judgement's time: the time the control cycle was off is not late."""
        self._last_cycle = None

    # --- frames ------------------------------------------------------------------------
    def frame_time(self, timestamp: Optional[float]) -> float:
        """
        Return the receive time of a frame on the master's clock, and note it as the newest.

        The bus stamps frames on the wall clock; the offset to the monotonic clock is taken
        now. A stamp that is missing, in the future or over a second old (a bus without
        timestamps, a clock step) is replaced by the time the frame is seen.
        """
        seen = self._clock()
        when = seen
        if self._bus_time and timestamp:
            stamped = timestamp - (time.time() - seen)
            if seen - 1.0 <= stamped <= seen + 0.001:
                when = min(stamped, seen)
        self.largest_receive_delay = max(self.largest_receive_delay, seen - when)
        if self.newest_frame is None or when > self.newest_frame:
            self.newest_frame = when
        self.newest_seen = seen
        return when

    def drive_tpdo(self, status: NodeStatus, statusword: int, position: int, when: float,
                   answered: int) -> None:
        """Take a drive's TPDO (statusword, position) received at `when`."""
        status.previous_position, status.previous_pdo_time = status.position, status.pdo_time
        status.statusword, status.position, status.pdo_time = statusword, position, when
        status.pdo_answer = answered

    def encoder_tpdo(self, status: NodeStatus, pitch: int, yaw: int, when: float,
                     answered: int) -> None:
        """Take an encoder module's TPDO (pitch, yaw counts) received at `when`."""
        status.previous_pitch, status.previous_yaw = status.pitch, status.yaw
        status.previous_pdo_time = status.pdo_time
        status.pitch, status.yaw, status.pdo_time = pitch, yaw, when
        status.pdo_answer = answered

    def heartbeat(self, status: NodeStatus, state: int, when: float) -> bool:
        """
        Take a heartbeat, its NMT state without the toggle bit; True for a boot-up.

        A boot-up means the node's object dictionary is back at the EDS defaults (no heartbeat,
        no PDOs): it is unconfigured until the master configures it again. (Also a node that
        did not answer at start and has just powered up.)
        """
        if status.heartbeat_time is not None and status.nmt_state is not None:
            self.largest_frame_gap = max(self.largest_frame_gap, when - status.heartbeat_time)
        status.heartbeat_time = when
        status.nmt_state = state
        if state != ol.NMT_STATE_BOOTUP:
            return False
        status.boots += 1
        if status.configured:
            status.configured = False
            status.config_error = 'booted (power cycle or reset): configuring again'
        return True

    def emcy(self, status: NodeStatus, code: int, when: float) -> None:
        """Take an EMCY: an active error until an EMCY with code 0x0000 (error reset)."""
        status.emcy_code = code
        status.emcy_time = when

    # --- judgement ----------------------------------------------------------------------
    def judge(self, now: float, active: bool, answered: int,
              started_at: Optional[float]) -> Tuple[bool, List[Event]]:
        """
        Classify every node (ok / stale / fault); return (any level changed, events).

        `active`: SYNC runs, so TPDOs are due (inactive, heartbeats still are); `answered`:
        SYNCs the pacing drive has answered; `started_at`: the last configure or activate
        (the timeouts' grace). A judgement that comes late (the control thread itself was
        starved) does not turn a node stale: its frames may be waiting, unprocessed, in the
        receive queue. The next one on time decides, so a real silence shows one control
        period later at most.
        """
        c = self.config
        late = active and self._last_cycle is not None and \
            now - self._last_cycle > LATE_CYCLE * c.control_period
        if active:
            self._last_cycle = now
        if late:
            self.late_cycles += 1
        grace = started_at is not None and now - started_at < max(
            c.heartbeat_timeout, c.encoder_timeout, c.drive_timeout) + 0.05
        reference = now  # "now" on the frames' time line (module docstring)
        if self._bus_time and self.newest_frame is not None and self.newest_seen is not None \
                and now - self.newest_seen <= BUS_SILENCE:
            reference = self.newest_frame
        changed = False
        events: List[Event] = []
        for node in self.nodes:
            health, level, message = self._classify(node, reference, active, answered, grace)
            if late and health == 'stale' and node.health == 'ok':
                continue  # decided by the next judgement on time
            if health != node.health or level != node.level:
                changed = True
            node.health, node.level, node.message = health, level, message
            events.append((node, health, message))
        return changed, events

    def _classify(self, node: NodeStatus, reference: float, active: bool, answered: int,
                  grace: bool) -> Tuple[str, int, str]:
        c = self.config
        pdo_timeout = c.drive_timeout if node.kind == 'drive' else c.encoder_timeout
        # TPDOs answer SYNCs: missing when the others answered more SYNCs since than the
        # timeout holds (a SYNC that comes late delays every answer alike), or, should no
        # drive answer at all, once the timeout and BUS_SILENCE are past.
        pdo_missing = (node.pdo_time is None or node.pdo_answer is None
                       or answered - node.pdo_answer > round(pdo_timeout / c.control_period)
                       or reference - node.pdo_time > pdo_timeout + BUS_SILENCE)
        state = (cia402.decode_state(node.statusword)
                 if node.kind == 'drive' and node.statusword is not None else None)
        if not node.configured:
            return 'stale', ERROR, node.config_error or 'not configured'
        if state is not None and cia402.is_fault(state):
            return 'fault', ERROR, f'fault: {state}, EMCY 0x{node.emcy_code:04X}'
        if node.emcy_code:  # an active error (EMCY 0x0000 = error reset)
            return 'fault', ERROR, f'fault: EMCY 0x{node.emcy_code:04X}'
        if node.heartbeat_time is None or reference - node.heartbeat_time > \
                c.heartbeat_timeout:
            if grace:
                return 'ok', OK, 'waiting for heartbeat'
            return 'stale', ERROR, 'stale: heartbeat lost'
        if not active:
            return 'ok', OK, 'inactive' + (f', {state.lower()}' if state else '')
        if pdo_missing:
            if grace:
                return 'ok', OK, 'waiting for TPDO'
            return 'stale', ERROR, 'stale: no TPDO'
        if node.nmt_state != ol.NMT_STATE_OPERATIONAL and not grace:
            return 'stale', ERROR, f'NMT state 0x{node.nmt_state:02X}, not operational'
        return 'ok', OK, state.lower() if state else 'ok'


def sample_interval(status: NodeStatus, now: float, period: float,
                    timeout: float) -> Optional[float]:
    """
    Return the time between a node's last two synchronous samples; None if stale or unknown.

    The devices sample at the SYNC, so the true interval is a whole number of SYNC-derived
    periods; the receive times only tell how many (their jitter would make velocity spikes).
    A node whose last TPDO is older than `timeout` has no interval (its velocity is 0).
    """
    if status.pdo_time is None or status.previous_pdo_time is None \
            or now - status.pdo_time > timeout:
        return None
    return max(1, round((status.pdo_time - status.previous_pdo_time) / period)) * period
