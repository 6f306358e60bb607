"""CANopen master of the six rack drives: start-up, the SYNC cycle, feedback and supervision.

Frames arrive on a receive thread of the master's and only update preallocated arrays
(feedback, heartbeats, counters) or hand SDO replies to the waiting caller. The cycle
(``send_cycle``) packs the RPDOs in place and sends them with a SYNC and, when due, the master's
own heartbeat; it raises only ``can.CanError`` (a bus fault). Start-up and reconfiguration use
blocking expedited SDO transfers, each with a timeout.

The safety net of CiA 301 / 402 is configured on every drive at start-up: the master's
heartbeat is consumed by each drive (0x1016), a lost master makes a drive quick-stop (0x6007 =
3), and a quick stop ends held in QUICK STOP ACTIVE on the quick-stop ramp (0x605A = 6).

Heartbeats of the drives are judged on the receive thread's horizon: the arrival time of the
newest frame the thread has taken off the bus (or the time it found the bus empty). A master
process that was not scheduled for a while has not read the bus up to now; it judges a drive
lost only on evidence it has read (a later frame of another node, or an empty bus), so a loaded
host does not trip it, while on a live bus a real loss is caught within its timeout.
"""

import collections
import dataclasses
import queue
import struct
import threading
import time

import can
import numpy as np

from . import cia402 as p402
from . import modes
from . import protocol as co
from .bus_budget import frame_bits
from .pdo import (
    COB_ID_INVALID,
    RPDO_BYTES,
    SYNCHRONOUS,
    TPDO_BYTES,
    TPDO_EVENT_TIMER,
    TPDO_TRANSMISSION,
    TPDOS,
    mapping_entry,
    pdo_struct,
)
from .protocol import CAN_ERR_BUSOFF, CAN_ERR_TX_TIMEOUT

# A process running the master has receive (and emulation) threads besides its executor; numpy's
# linalg releases the GIL and getting it back can wait a whole switch interval (5 ms by default,
# longer than a cycle; the command check's small SVD was seen an order of magnitude slower in
# the driver than alone). 0.5 ms bounds that wait. The default of can_driver's
# gil_switch_interval parameter; its node sets it for its process (nothing here sets it).
GIL_SWITCH_INTERVAL = 5e-4
RECEIVE_FAILURES = 50   # receive errors in a row that make a bus fault
BOOT_RESEND = 0.25      # [s] NMT reset communication repeated while boot-ups are missing
_TPDO_MOTION = pdo_struct(TPDOS[0])
_TPDO_STATUS = pdo_struct(TPDOS[1])


class CanStartupError(RuntimeError):
    """The drives could not be brought up; the message names the drives and the step."""


class SdoTimeoutError(CanStartupError):
    """A drive did not answer an SDO request in time."""


@dataclasses.dataclass(frozen=True)
class MasterConfig:
    """What the master writes to the drives and how it supervises them (SI units, counts)."""

    node_ids: tuple
    rate: float                          # control (SYNC) rate [Hz]
    mode: int = p402.MODE_CSP            # 0x6060 code of a commandable mode (modes.py)
    heartbeat_period: float = 0.05       # producer heartbeat of each drive [s]
    heartbeat_timeout: float = 0.2       # consumer: a drive silent this long is lost [s]
    feedback_timeout: float = 0.1        # no TPDO for this long while operational [s]
    sdo_timeout: float = 0.1             # per SDO transfer [s]
    boot_timeout: float = 1.0            # boot-up messages after reset communication [s]
    send_timeout: float = 0.002          # per frame; a full transmit queue is a bus fault [s]
    soft_limits: tuple = ()              # per drive (min, max) [counts]
    max_velocity: int = 0                # 0x607F [counts/s]
    profile_velocity: int = 0            # PP: 0x6081 [counts/s]
    profile_acceleration: int = 0        # PP: 0x6083 [counts/s^2]
    quick_stop_deceleration: int = 0     # 0x6085 [counts/s^2]
    master_node_id: int = 127            # the node id of the master's own heartbeat
    master_heartbeat_period: float = 0.05     # the master's heartbeat [s]
    master_heartbeat_timeout: float = 0.25    # consumer time written to each drive (0x1016) [s]
    vendor_id: int = 0                   # 0x1018:1 each drive must report; 0: any
    product_code: int = 0                # 0x1018:2 each drive must report; 0: any

    def __post_init__(self):
        ids = tuple(self.node_ids)
        if len(ids) != 6 or len(set(ids)) != 6:
            raise ValueError('node_ids needs six distinct CANopen ids, got %s' % (ids,))
        for nid in ids:
            co.check_node_id(nid)
        mode = modes.by_code(self.mode)
        if mode is None or not mode.commandable:
            raise ValueError('mode must be the code of one of %s, got %r' % (', '.join(
                '%s (%d)' % (n, modes.MODES[n].code) for n in modes.commandable_names()),
                self.mode))
        if self.heartbeat_timeout <= self.heartbeat_period:
            raise ValueError('heartbeat_timeout %.3g s must exceed heartbeat_period %.3g s'
                             % (self.heartbeat_timeout, self.heartbeat_period))
        co.check_node_id(self.master_node_id)
        if self.master_node_id in ids:
            raise ValueError('master_node_id %d is also a drive of node_ids %s: the master '
                             'needs an id of its own' % (self.master_node_id, ids))
        if not 2 * self.master_heartbeat_period <= self.master_heartbeat_timeout <= 65.535:
            raise ValueError('master_heartbeat_timeout %.3g s must be at least twice '
                             'master_heartbeat_period %.3g s (and at most 65.535 s, 0x1016)'
                             % (self.master_heartbeat_timeout, self.master_heartbeat_period))


def interpolation_period(period):
    """(mantissa, exponent) of 0x60C2 for a period [s]: the finest power of ten that fits."""
    for exponent in (-4, -3, -2, -1):
        mantissa = round(period * 10 ** -exponent)
        if mantissa <= 255:
            return max(1, mantissa), exponent
    raise ValueError('cycle period %.3g s does not fit 0x60C2' % period)


class CanMaster:
    """Master side of the six drives on one bus.

    Parameters
    ----------
    bus_factory : callable
        Returns an open python-can bus; called again by :meth:`reopen` after a bus fault.
    config : MasterConfig
    clock : callable
        Monotonic time [s].
    """

    def __init__(self, bus_factory, config, clock=time.monotonic):
        self.config = config
        self.clock = clock
        self.node_ids = tuple(config.node_ids)
        self._index = {nid: i for i, nid in enumerate(self.node_ids)}
        n = len(self.node_ids)
        self.statusword = np.zeros(n, dtype=np.int64)
        self.position = np.zeros(n, dtype=np.int64)        # [counts]
        self.velocity = np.zeros(n, dtype=np.int64)        # [counts/s]
        self.last_feedback = np.full(n, -np.inf)
        self.last_heartbeat = np.full(n, -np.inf)           # arrival times
        self.horizon = -np.inf                              # the bus is read up to here
        self.nmt_state = [None] * n
        self.error_code = np.zeros(n, dtype=np.int64)      # last EMCY code per drive
        self.emcy_events = collections.deque(maxlen=64)    # (time, node id, code, register)
        self.counters = collections.Counter()
        self.bits_on_bus = 0                               # worst-case bits seen and sent
        self.bus_error = None
        self.feedback_cycle = np.zeros(n, dtype=np.int64)  # SYNC count at the last feedback
        self.identity = {}                                 # node id -> 0x1018 values
        self.unsupported = {}                              # node id -> optional objects absent
        self.pdo_records = {}                              # node id -> (RPDOs, TPDOs) it has
        self._booted = set()
        self._sdo_replies = {nid: queue.Queue(maxsize=4) for nid in self.node_ids}
        self._handlers = self._frame_handlers()
        self._rpdo_layout = pdo_struct(modes.by_code(config.mode).rpdo)
        self._sdo_lock = threading.Lock()
        self._rpdo = [can.Message(arbitration_id=co.RPDO_BASE[0] + nid, data=bytearray(
            RPDO_BYTES[0]), is_extended_id=False) for nid in self.node_ids]
        self._sync = can.Message(arbitration_id=co.SYNC_ID, data=b'', is_extended_id=False)
        self._heartbeat = can.Message(arbitration_id=co.HEARTBEAT_BASE + config.master_node_id,
                                      data=bytes((co.OPERATIONAL,)), is_extended_id=False)
        self._next_heartbeat = -np.inf
        self._cycle_bits = frame_bits(0) + sum(frame_bits(len(m.data)) for m in self._rpdo)
        # Identifiers the master sends itself: read back, they are its own frames (udp_multicast
        # delivers every frame to every socket on the host, the sender's too) or a second master.
        self._own_ids = frozenset(
            [co.NMT_ID, co.SYNC_ID, co.HEARTBEAT_BASE + config.master_node_id]
            + [base + nid for nid in self.node_ids for base in co.RPDO_BASE + (co.SDO_RX_BASE,)])
        self._bus_factory = bus_factory
        self.bus = None
        self._receiver = None
        self._receiving = threading.Event()
        self._open()

    # --------------------------------------------------------------------------- bus handling
    def _open(self):
        self.bus = self._bus_factory()
        self._receiving.set()
        self._receiver = threading.Thread(target=self._receive, args=(self.bus,),
                                          name='dsbeam-can-receive', daemon=True)
        self._receiver.start()

    def close(self):
        """Stop the receive thread and release the bus."""
        if self._receiver is not None:
            self._receiving.clear()
            self._receiver.join(timeout=1.0)
            self._receiver = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def reopen(self):
        """Close and reopen the bus after a bus fault, then configure the drives again."""
        self.close()
        self.bus_error = None
        self._open()
        self.start_up()

    def _note_bus_error(self, reason):
        self.counters['bus_errors'] += 1
        if self.bus_error is None:
            self.bus_error = reason

    # ------------------------------------------------------------------------------ receive
    def _receive(self, bus):
        """Receive thread: every frame to its decoder; the horizon up to which the bus is read."""
        failures = 0
        while self._receiving.is_set():
            try:
                msg = bus.recv(timeout=0.01)
            except (can.CanError, OSError, ValueError) as exc:
                # One bad datagram (udp_multicast: not a frame) is counted; a bus that keeps
                # failing is a bus fault.
                failures += 1
                self.counters['receive_errors'] += 1
                if failures < RECEIVE_FAILURES or not self._receiving.is_set():
                    continue
                if self._receiving.is_set():
                    self._note_bus_error('receive failed: %s' % exc)
                return
            failures = 0
            now = self.clock()
            if msg is None:
                self.horizon = now           # the bus was empty: read up to now
                continue
            # The frame's arrival, from its receive stamp (wall clock), when it is plausible.
            lag = time.time() - msg.timestamp
            arrival = now - lag if 0.0 <= lag < 5.0 else now
            if arrival > self.horizon:
                self.horizon = arrival
            self._on_frame(msg, arrival)

    def _on_frame(self, msg, now):
        """Decode one frame that arrived at ``now`` into the feedback arrays (never raises)."""
        self.counters['received'] += 1
        if msg.is_error_frame:
            return self._on_error_frame(msg)
        cob = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
            self.counters['unexpected'] += 1
            return
        if cob in self._own_ids:
            self.counters['own_frames'] += 1
            return
        self.bits_on_bus += frame_bits(min(len(msg.data), 8))
        function, nid = cob & co.COB_FUNCTION_MASK, cob & co.COB_NODE_MASK
        i = self._index.get(nid)
        handler = self._handlers.get(function)
        if i is None or handler is None:
            self.counters['unexpected'] += 1
            return
        try:
            handler(i, nid, msg.data, now)
        except (co.FrameError, struct.error, queue.Full):
            self.counters['malformed'] += 1

    def _frame_handlers(self):
        """Decoder of each COB function code a drive sends: (index, node id, data, time)."""
        return {co.TPDO_BASE[0]: self._on_motion_pdo, co.TPDO_BASE[1]: self._on_status_pdo,
                co.HEARTBEAT_BASE: self._on_heartbeat, co.EMCY_BASE: self._on_emcy,
                co.SDO_TX_BASE: self._on_sdo_reply}

    def _on_motion_pdo(self, i, nid, data, now):
        if len(data) != TPDO_BYTES[0]:
            raise co.FrameError('TPDO1 of %d bytes' % len(data))
        self.position[i], self.velocity[i] = _TPDO_MOTION.unpack(data)
        self.last_feedback[i] = now
        self.feedback_cycle[i] = self.counters['cycles']

    def _on_status_pdo(self, i, nid, data, now):
        if len(data) != TPDO_BYTES[1]:
            raise co.FrameError('TPDO2 of %d bytes' % len(data))
        self.statusword[i], = _TPDO_STATUS.unpack(data)

    def _on_heartbeat(self, i, nid, data, now):
        state = co.decode_heartbeat(data)
        self.nmt_state[i] = state
        self.last_heartbeat[i] = now
        if state == co.BOOT_UP:
            self._booted.add(nid)

    def _on_emcy(self, i, nid, data, now):
        code, register = co.decode_emcy(data)
        self.error_code[i] = code
        self.emcy_events.append((now, nid, code, register))
        self.counters['emcy'] += 1

    def _on_sdo_reply(self, i, nid, data, now):
        self._sdo_replies[nid].put_nowait(co.decode_sdo_response(data))

    def _on_error_frame(self, msg):
        self.counters['error_frames'] += 1
        cls = msg.arbitration_id
        if cls & CAN_ERR_BUSOFF:
            self._note_bus_error('bus-off (the controller left the bus after too many errors)')
        elif cls & CAN_ERR_TX_TIMEOUT:
            self._note_bus_error('transmit timeout')
        # Other classes (warnings, error passive, protocol errors) are counted, not fatal.

    # ---------------------------------------------------------------------------------- SDO
    def sdo_write(self, nid, obj, value):
        """Expedited SDO download of ``value`` to object ``obj`` of drive ``nid`` (blocking)."""
        index, subindex, size, signed = obj
        self._sdo(nid, co.sdo_download(index, subindex, value, size, signed), index, subindex)

    def sdo_read(self, nid, obj):
        """Expedited SDO upload of object ``obj`` of drive ``nid``; the value (blocking).

        An answer without a size indication carries four bytes: the object's size of them count.
        """
        index, subindex, size, signed = obj
        raw = self._sdo(nid, co.sdo_upload_request(index, subindex), index, subindex)
        return int.from_bytes(raw[:size], 'little', signed=signed)

    def sdo_read_optional(self, nid, obj):
        """Like :meth:`sdo_read`, but None when the drive has no such object or sub-index."""
        try:
            return self.sdo_read(nid, obj)
        except co.SdoAbortError as exc:
            if exc.code in co.MISSING_OBJECT_ABORTS:
                return None
            raise

    def _sdo(self, nid, data, index, subindex):
        replies = self._sdo_replies[nid]
        with self._sdo_lock:
            while not replies.empty():
                replies.get_nowait()          # a late reply to an earlier, timed-out request
            self._send(can.Message(arbitration_id=co.SDO_RX_BASE + nid, data=data,
                                   is_extended_id=False))
            deadline = self.clock() + self.config.sdo_timeout
            while True:
                try:
                    kind, r_index, r_sub, payload = replies.get(
                        timeout=max(0.0, deadline - self.clock()))
                except queue.Empty:
                    raise SdoTimeoutError('drive %d did not answer SDO 0x%04X:%d within %.3g s'
                                     % (nid, index, subindex, self.config.sdo_timeout)) from None
                if (r_index, r_sub) != (index, subindex):
                    self.counters['malformed'] += 1
                    continue
                if kind == 'abort':
                    raise co.SdoAbortError(nid, index, subindex, payload)
                return payload

    # ------------------------------------------------------------------------------ start-up
    def start_up(self):
        """NMT reset communication, boot-up, SDO configuration of every drive, NMT start.

        Raises CanStartupError (or SdoAbortError) naming the drive and the step that failed.
        """
        cfg = self.config
        self._booted.clear()
        deadline = self.clock() + cfg.boot_timeout
        # Reset communication again while drives are missing: drives powered up after the
        # first command (a device still booting) boot up on a later one.
        resend = -np.inf
        while self._booted != set(self.node_ids) and self.clock() < deadline:
            if self.clock() >= resend:
                self._send(can.Message(arbitration_id=co.NMT_ID, data=co.nmt(
                    co.NMT_RESET_COMMUNICATION)[1], is_extended_id=False))
                resend = self.clock() + BOOT_RESEND
            time.sleep(0.002)   # start-up only: waiting for boot-up frames, bounded
        missing = sorted(set(self.node_ids) - self._booted)
        if missing:
            raise CanStartupError('drives %s sent no boot-up within %.3g s after NMT reset '
                                  'communication: check power, wiring, node ids and bitrate'
                                  % (missing, cfg.boot_timeout))
        for i, nid in enumerate(self.node_ids):
            self._configure(nid, i)
        # The drives consume the master's heartbeat from its first frame on: the first cycle's
        # (whatever time passes before the node's cycle starts is not a lost master).
        self._next_heartbeat = -np.inf
        self._send(can.Message(arbitration_id=co.NMT_ID, data=co.nmt(co.NMT_START)[1],
                               is_extended_id=False))
        # Supervision starts now: feedback comes with the first SYNC, heartbeats by period.
        self.last_feedback[:] = -np.inf
        self.feedback_cycle[:] = self.counters['cycles']
        self.last_heartbeat[:] = np.maximum(self.last_heartbeat, self.clock())

    def _configure(self, nid, i):
        cfg = self.config
        device_type = self.sdo_read(nid, co.DEVICE_TYPE)
        if device_type & co.DEVICE_PROFILE_MASK != co.CIA402_PROFILE:
            raise CanStartupError('node %d is not a CiA 402 drive (device type 0x%08X)'
                                  % (nid, device_type))
        self._check_identity(nid)
        self.sdo_write(nid, co.PRODUCER_HEARTBEAT_TIME, round(cfg.heartbeat_period * 1000))
        self._configure_pdos(nid)
        self.sdo_write(nid, p402.MODES_OF_OPERATION, cfg.mode)
        mantissa, exponent = interpolation_period(1.0 / cfg.rate)
        self.sdo_write(nid, p402.INTERPOLATION_PERIOD, mantissa)
        self.sdo_write(nid, p402.INTERPOLATION_EXPONENT, exponent)
        if cfg.soft_limits:
            low, high = cfg.soft_limits[i]
            self.sdo_write(nid, p402.SOFT_LIMIT_MIN, int(low))
            self.sdo_write(nid, p402.SOFT_LIMIT_MAX, int(high))
        for obj, value in ((p402.MAX_PROFILE_VELOCITY, cfg.max_velocity),
                           (p402.PROFILE_VELOCITY, cfg.profile_velocity),
                           (p402.PROFILE_ACCELERATION, cfg.profile_acceleration),
                           (p402.QUICK_STOP_DECELERATION, cfg.quick_stop_deceleration)):
            if value:
                self.sdo_write(nid, obj, int(value))
        self._configure_safety(nid)

    def _check_identity(self, nid):
        """Read 0x1018 (vendor id is mandatory); refuse a drive that is not the configured one."""
        cfg = self.config
        ident = {'vendor_id': self.sdo_read(nid, co.VENDOR_ID)}
        for name, obj in (('product_code', co.PRODUCT_CODE), ('revision', co.REVISION_NUMBER),
                          ('serial', co.SERIAL_NUMBER)):
            ident[name] = self.sdo_read_optional(nid, obj)
        self.identity[nid] = ident
        for name, wanted in (('vendor_id', cfg.vendor_id), ('product_code', cfg.product_code)):
            if wanted and ident[name] != wanted:
                have = 'none' if ident[name] is None else '0x%08X' % ident[name]
                raise CanStartupError('node %d reports %s %s (0x1018), configured 0x%08X: not '
                                      'the drive this driver is set up for' % (
                                          nid, name.replace('_', ' '), have, wanted))

    def _configure_safety(self, nid):
        """The drive's reaction to a lost master and to a quick stop, and its SYNC period."""
        cfg = self.config
        consumer = cfg.master_node_id << 16 | round(cfg.master_heartbeat_timeout * 1000)
        for obj, value, what in (
                (co.CONSUMER_HEARTBEAT_TIME, consumer, 'consume the master heartbeat (0x1016)'),
                (p402.ABORT_CONNECTION_OPTION, p402.ABORT_CONNECTION_QUICK_STOP,
                 'quick-stop when the master is lost (0x6007 = 3)'),
                (p402.QUICK_STOP_OPTION, p402.QUICK_STOP_RAMP_AND_HOLD,
                 'hold in QUICK STOP ACTIVE after a quick stop (0x605A = 6)')):
            try:
                self.sdo_write(nid, obj, value)
            except co.SdoAbortError as exc:
                raise CanStartupError('drive %d cannot %s: %s; without it a lost master or a '
                                      'safe stop does not end in a braked hold' % (nid, what, exc)
                                      ) from None
        missing = []
        try:
            self.sdo_write(nid, co.COMMUNICATION_CYCLE_PERIOD, round(1e6 / cfg.rate))
        except co.SdoAbortError as exc:
            if exc.code not in co.MISSING_OBJECT_ABORTS:
                raise
            missing.append('0x1006 communication cycle period')
        self.unsupported[nid] = missing

    def _pdo_count(self, nid, base):
        """How many of the four predefined PDO records from ``base`` the drive has."""
        for n in range(co.PDO_RECORDS):
            if self.sdo_read_optional(nid, (base + n, co.PDO_COB_ID, 4, False)) is None:
                return n
        return co.PDO_RECORDS

    def _configure_pdos(self, nid):
        """Map the PDOs the driver needs; disable the drive's others; refuse if it lacks some."""
        cfg = self.config
        rpdos, tpdos = (modes.by_code(cfg.mode).rpdo,), TPDOS   # the set-point is the mode's
        have = (self._pdo_count(nid, co.RPDO_COMMUNICATION),
                self._pdo_count(nid, co.TPDO_COMMUNICATION))
        self.pdo_records[nid] = have
        if have[0] < len(rpdos) or have[1] < len(tpdos):
            raise CanStartupError('drive %d has %d RPDO and %d TPDO records (0x1400.., '
                                  '0x1800..); the driver needs %d and %d' % (
                                      nid, have[0], have[1], len(rpdos), len(tpdos)))
        for n in range(have[0]):
            self._map_pdo(nid, co.RPDO_COMMUNICATION + n, co.RPDO_MAPPING + n,
                          co.RPDO_BASE[n] + nid, rpdos[n] if n < len(rpdos) else (), SYNCHRONOUS)
        for n in range(have[1]):
            comm, mapping, cob = (co.TPDO_COMMUNICATION + n, co.TPDO_MAPPING + n,
                                  co.TPDO_BASE[n] + nid)
            if n < len(tpdos):
                self._map_pdo(nid, comm, mapping, cob, tpdos[n], TPDO_TRANSMISSION[n],
                              TPDO_EVENT_TIMER[n])
            else:
                self._map_pdo(nid, comm, mapping, cob, ())

    def _map_pdo(self, nid, comm, mapping, cob_id, objects, transmission=SYNCHRONOUS,
                 event_timer=0):
        """CiA 301 order: disable the PDO, clear, map, set the count and type, enable."""
        cob_object = (comm, co.PDO_COB_ID, 4, False)
        self.sdo_write(nid, cob_object, cob_id | COB_ID_INVALID)
        if not objects:
            return
        self.sdo_write(nid, (mapping, 0, 1, False), 0)
        for sub, obj in enumerate(objects, start=1):
            self.sdo_write(nid, (mapping, sub, 4, False), mapping_entry(obj))
        self.sdo_write(nid, (mapping, 0, 1, False), len(objects))
        self.sdo_write(nid, (comm, co.PDO_TRANSMISSION_TYPE, 1, False), transmission)
        if comm >= co.TPDO_COMMUNICATION:
            self.sdo_write(nid, (comm, co.PDO_EVENT_TIMER, 2, False), event_timer)
        self.sdo_write(nid, cob_object, cob_id)

    # -------------------------------------------------------------------------------- cycle
    def send_cycle(self, controlwords, targets):
        """Send each drive's RPDO (controlword, set-point), the SYNC, the heartbeat when due.

        Raises can.CanError on a bus fault (noted in ``bus_error``).
        """
        try:
            for i, msg in enumerate(self._rpdo):
                self._rpdo_layout.pack_into(msg.data, 0, int(controlwords[i]), int(targets[i]))
                self.bus.send(msg, timeout=self.config.send_timeout)
            self.bus.send(self._sync, timeout=self.config.send_timeout)
            self._send_heartbeat(self.clock())
        except can.CanError as exc:
            self._note_bus_error('send failed: %s' % exc)
            raise
        self.counters['cycles'] += 1
        self.bits_on_bus += self._cycle_bits

    def _send_heartbeat(self, now):
        # From the cycle: a master whose cycle stops is a lost master to the drives.
        if now >= self._next_heartbeat:
            self.bus.send(self._heartbeat, timeout=self.config.send_timeout)
            self.bits_on_bus += frame_bits(1)
            self.counters['heartbeats_sent'] += 1
            self._next_heartbeat = max(self._next_heartbeat + self.config.master_heartbeat_period,
                                       now)

    def has_feedback(self):
        """Whether every drive has sent its cyclic feedback since start-up."""
        return bool(np.all(np.isfinite(self.last_feedback)))

    def _send(self, msg):
        try:
            self.bus.send(msg, timeout=self.config.sdo_timeout)
        except can.CanError as exc:
            self._note_bus_error('send failed: %s' % exc)
            raise CanStartupError('cannot send on the bus: %s' % exc) from None
        self.bits_on_bus += frame_bits(len(msg.data))

    # ---------------------------------------------------------------------------- supervision
    def power_states(self):
        """CiA 402 power state per drive (None where the statusword matches none)."""
        return [p402.decode_statusword(int(w)) for w in self.statusword]

    def needs_start_up(self):
        """Whether a drive left OPERATIONAL since start-up (its heartbeat says so)."""
        return any(state not in (None, co.OPERATIONAL) for state in self.nmt_state)

    def lost_drives(self):
        """Node ids whose heartbeat is older than ``heartbeat_timeout`` at the read horizon."""
        age = self.horizon - self.last_heartbeat
        return [nid for nid, a in zip(self.node_ids, age, strict=True)
                if a > self.config.heartbeat_timeout]

    def supervise(self, now):
        """The first reason for a safe stop, or None.

        In order: bus fault, receive thread stalled, lost drives (heartbeat, judged at the
        horizon), missing feedback, drive fault.
        """
        cfg = self.config
        if self.bus_error is not None:
            return 'CAN bus fault: %s' % self.bus_error
        stalled = now - self.horizon
        if stalled > max(1.0, 5 * cfg.heartbeat_timeout):
            return 'CAN receive stalled: the bus was last read %.3g s ago' % stalled
        lost = self.lost_drives()
        if lost:
            age = self.horizon - self.last_heartbeat[self._index[lost[0]]]
            return ('drive%s %s lost: no heartbeat for %.3g s (timeout %.3g s); the other '
                    'drives hold' % ('s' if len(lost) > 1 else '',
                                     ', '.join(str(n) for n in lost), age, cfg.heartbeat_timeout))
        # Feedback answers SYNCs: a drive is late when it missed the SYNCs of feedback_timeout
        # (at least 3), not when this process was slow to send them.
        missed = self.counters['cycles'] - self.feedback_cycle
        i = int(np.argmax(missed))
        if missed[i] > max(3, cfg.feedback_timeout * cfg.rate):
            return ('drive %d sent no PDO feedback for %d SYNCs (%.3g s; timeout %.3g s)'
                    % (self.node_ids[i], missed[i], now - self.last_feedback[i],
                       cfg.feedback_timeout))
        for i, word in enumerate(self.statusword):
            if p402.decode_statusword(int(word)) in (p402.PowerState.FAULT,
                                                     p402.PowerState.FAULT_REACTION_ACTIVE):
                code = int(self.error_code[i])
                return 'drive %d fault: EMCY 0x%04X (%s)' % (self.node_ids[i], code,
                                                            co.emcy_name(code))
        return None
