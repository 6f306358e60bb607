"""CANopen master of the six rack drives: start-up, the SYNC cycle, feedback and supervision.

Frames arrive on a python-can Notifier thread and only update preallocated arrays (feedback,
heartbeats, counters) or hand SDO replies to the waiting caller. The cycle (``send_cycle``) packs
the RPDOs in place and sends them with a SYNC; it raises only ``can.CanError`` (a bus fault).
Start-up and reconfiguration use blocking expedited SDO transfers, each with a timeout.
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


def interpolation_period(period):
    """(mantissa, exponent) of 0x60C2 for a period [s]: the finest power of ten that fits."""
    for exponent in (-4, -3, -2, -1):
        mantissa = round(period * 10 ** -exponent)
        if mantissa <= 255:
            return max(1, mantissa), exponent
    raise ValueError('cycle period %.3g s does not fit 0x60C2' % period)


class _Listener(can.Listener):
    def __init__(self, master):
        self.master = master

    def on_message_received(self, msg):
        self.master._on_frame(msg)

    def on_error(self, exc):
        self.master._note_bus_error('receive failed: %s' % exc)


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
        self.last_heartbeat = np.full(n, -np.inf)
        self.nmt_state = [None] * n
        self.error_code = np.zeros(n, dtype=np.int64)      # last EMCY code per drive
        self.emcy_events = collections.deque(maxlen=64)    # (time, node id, code, register)
        self.counters = collections.Counter()
        self.bits_on_bus = 0                               # worst-case bits seen and sent
        self.bus_error = None
        self.feedback_cycle = np.zeros(n, dtype=np.int64)  # SYNC count at the last feedback
        self._booted = set()
        self._sdo_replies = {nid: queue.Queue(maxsize=4) for nid in self.node_ids}
        self._handlers = self._frame_handlers()
        self._rpdo_layout = pdo_struct(modes.by_code(config.mode).rpdo)
        self._sdo_lock = threading.Lock()
        self._rpdo = [can.Message(arbitration_id=co.RPDO_BASE[0] + nid, data=bytearray(
            RPDO_BYTES[0]), is_extended_id=False) for nid in self.node_ids]
        self._sync = can.Message(arbitration_id=co.SYNC_ID, data=b'', is_extended_id=False)
        self._cycle_bits = frame_bits(0) + sum(frame_bits(len(m.data)) for m in self._rpdo)
        self._bus_factory = bus_factory
        self.bus = None
        self._notifier = None
        self._open()

    # --------------------------------------------------------------------------- bus handling
    def _open(self):
        self.bus = self._bus_factory()
        self._notifier = can.Notifier(self.bus, [_Listener(self)], timeout=0.05)

    def close(self):
        """Stop the receive thread and release the bus."""
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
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
    def _on_frame(self, msg):
        """Notifier thread: decode one frame into the feedback arrays (never raises)."""
        now = self.clock()
        self.counters['received'] += 1
        self.bits_on_bus += frame_bits(min(len(msg.data), 8))
        if msg.is_error_frame:
            return self._on_error_frame(msg)
        cob = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
            self.counters['unexpected'] += 1
            return
        function, nid = cob & co.COB_FUNCTION_MASK, cob & co.COB_NODE_MASK
        i = self._index.get(nid)
        if i is None or cob in (co.NMT_ID, co.SYNC_ID):
            self.counters['unexpected'] += 1
            return
        handler = self._handlers.get(function)
        if handler is None:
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
        """Expedited SDO upload of object ``obj`` of drive ``nid``; the value (blocking)."""
        index, subindex, _, signed = obj
        raw = self._sdo(nid, co.sdo_upload_request(index, subindex), index, subindex)
        return int.from_bytes(raw, 'little', signed=signed)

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
        self._send(can.Message(arbitration_id=co.NMT_ID, data=co.nmt(
            co.NMT_RESET_COMMUNICATION)[1], is_extended_id=False))
        deadline = self.clock() + cfg.boot_timeout
        while self._booted != set(self.node_ids) and self.clock() < deadline:
            time.sleep(0.002)   # start-up only: waiting for boot-up frames, bounded
        missing = sorted(set(self.node_ids) - self._booted)
        if missing:
            raise CanStartupError('drives %s sent no boot-up within %.3g s after NMT reset '
                                  'communication: check power, wiring, node ids and bitrate'
                                  % (missing, cfg.boot_timeout))
        for i, nid in enumerate(self.node_ids):
            self._configure(nid, i)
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
        self.sdo_write(nid, co.PRODUCER_HEARTBEAT_TIME, round(cfg.heartbeat_period * 1000))
        rpdos = (modes.by_code(cfg.mode).rpdo,)     # the set-point object is the mode's
        for n in range(co.PDO_RECORDS):
            self._map_pdo(nid, co.RPDO_COMMUNICATION + n, co.RPDO_MAPPING + n,
                          co.RPDO_BASE[n] + nid, rpdos[n] if n < len(rpdos) else (), SYNCHRONOUS)
        for n in range(co.PDO_RECORDS):
            comm, mapping, cob = (co.TPDO_COMMUNICATION + n, co.TPDO_MAPPING + n,
                                  co.TPDO_BASE[n] + nid)
            if n < len(TPDOS):
                self._map_pdo(nid, comm, mapping, cob, TPDOS[n], TPDO_TRANSMISSION[n],
                              TPDO_EVENT_TIMER[n])
            else:
                self._map_pdo(nid, comm, mapping, cob, ())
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
        """Send each drive's RPDO (controlword, the mode's set-point), then the SYNC.

        Raises can.CanError on a bus fault (noted in ``bus_error``).
        """
        try:
            for i, msg in enumerate(self._rpdo):
                self._rpdo_layout.pack_into(msg.data, 0, int(controlwords[i]), int(targets[i]))
                self.bus.send(msg, timeout=self.config.send_timeout)
            self.bus.send(self._sync, timeout=self.config.send_timeout)
        except can.CanError as exc:
            self._note_bus_error('send failed: %s' % exc)
            raise
        self.counters['cycles'] += 1
        self.bits_on_bus += self._cycle_bits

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

    def supervise(self, now):
        """The first reason for a safe stop, or None.

        In order: bus fault, lost drive (heartbeat), missing feedback, drive fault.
        """
        cfg = self.config
        if self.bus_error is not None:
            return 'CAN bus fault: %s' % self.bus_error
        age = now - self.last_heartbeat
        i = int(np.argmax(age))
        if age[i] > cfg.heartbeat_timeout:
            return ('drive %d lost: no heartbeat for %.3g s (timeout %.3g s)'
                    % (self.node_ids[i], age[i], cfg.heartbeat_timeout))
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
