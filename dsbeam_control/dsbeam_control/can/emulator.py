"""Emulated CiA 402 rack drives on a python-can bus (the ``virtual`` interface here).

Each :class:`EmulatedDrive` is a CANopen slave: NMT, an expedited SDO server over its object
dictionary, PDOs mapped by the master, heartbeat producer, EMCY producer, the CiA 402 power state
machine, and cyclic synchronous position (CSP), profile position (PP) and homing (method 37)
modes driving a motor model (velocity-limited first-order lag, quantised to counts). Fault
injection: a drive fault with its EMCY code, a silent drive (no frames at all: a lost drive).

:class:`DriveEmulation` runs the drives of one bus in a thread of the caller's process: python-can
``virtual`` buses connect only inside a process.
"""

import math
import threading
import time

import can

from . import cia402 as p402
from . import modes
from . import protocol as co
from .pdo import COB_ID_INVALID, ON_CHANGE, SYNCHRONOUS, pdo_struct, unpack_mapping_entry

# Objects the master may not write.
_READ_ONLY = {co.DEVICE_TYPE[:2], co.ERROR_REGISTER[:2], p402.ERROR_CODE[:2], p402.STATUSWORD[:2],
              p402.MODES_DISPLAY[:2], p402.POSITION_ACTUAL[:2], p402.VELOCITY_ACTUAL[:2]}
_DEVICE_TYPE_SERVO = 0x00020192   # CiA 402, servo drive


def _object_table():
    """(index, subindex) -> (size, signed) of every object of the emulated dictionary."""
    table = {}
    for obj in (co.DEVICE_TYPE, co.ERROR_REGISTER, co.PRODUCER_HEARTBEAT_TIME, p402.ERROR_CODE,
                p402.CONTROLWORD, p402.STATUSWORD, p402.MODES_OF_OPERATION, p402.MODES_DISPLAY,
                p402.POSITION_ACTUAL, p402.VELOCITY_ACTUAL, p402.TARGET_POSITION,
                p402.TARGET_VELOCITY,
                p402.HOME_OFFSET, p402.SOFT_LIMIT_MIN, p402.SOFT_LIMIT_MAX,
                p402.MAX_PROFILE_VELOCITY, p402.PROFILE_VELOCITY, p402.PROFILE_ACCELERATION,
                p402.QUICK_STOP_DECELERATION, p402.HOMING_METHOD, p402.INTERPOLATION_PERIOD,
                p402.INTERPOLATION_EXPONENT):
        table[obj[:2]] = obj[2:]
    for base in (co.RPDO_COMMUNICATION, co.TPDO_COMMUNICATION):   # COB-ID, transmission type
        for n in range(co.PDO_RECORDS):
            table[(base + n, co.PDO_COB_ID)] = (4, False)
            table[(base + n, co.PDO_TRANSMISSION_TYPE)] = (1, False)
            if base == co.TPDO_COMMUNICATION:
                table[(base + n, co.PDO_EVENT_TIMER)] = (2, False)   # [ms]
    for base in (co.RPDO_MAPPING, co.TPDO_MAPPING):           # PDO mapping: count, up to 8
        for n in range(co.PDO_RECORDS):
            table[(base + n, 0)] = (1, False)
            for sub in range(1, 9):
                table[(base + n, sub)] = (4, False)
    return table


_TABLE = _object_table()
_NO_MODE = modes.DriveMode()     # no mode of operation set yet: the motor is held


class EmulatedDrive:
    """One emulated CiA 402 servo drive (a CANopen slave)."""

    def __init__(self, node_id, send, position=0, max_velocity=2.0e5, lag=0.002):
        self.node_id = co.check_node_id(node_id)
        self._send = send
        self.lag = lag
        self.position = float(position)        # motor position [counts]
        self.velocity = 0.0                    # [counts/s]
        self.od = {key: 0 for key in _TABLE}
        self.od.update({co.DEVICE_TYPE[:2]: _DEVICE_TYPE_SERVO, p402.MAX_PROFILE_VELOCITY[:2]:
                        int(max_velocity), p402.PROFILE_VELOCITY[:2]: int(max_velocity / 4),
                        p402.PROFILE_ACCELERATION[:2]: int(max_velocity * 10),
                        p402.QUICK_STOP_DECELERATION[:2]: int(max_velocity * 50),
                        p402.SOFT_LIMIT_MIN[:2]: -2 ** 31, p402.SOFT_LIMIT_MAX[:2]: 2 ** 31 - 1})
        self.silent = False                    # no frames at all: a lost drive
        self.heartbeat_lost = False            # PDOs continue, heartbeats stop
        self.nmt_state = None
        self.power = p402.PowerState.NOT_READY_TO_SWITCH_ON
        self._pending_rpdo = {}
        self._last_controlword = 0
        # Mode state (modes.py reads and writes these): the set-point being moved to, whether a
        # PP set-point was acknowledged, whether homing is done.
        self.setpoint = self.position
        self.setpoint_acknowledged = False
        self.homed = False
        self._next_heartbeat = 0.0
        self._event_sent = {}                  # TPDO number -> (data, time) last sent on change
        self._next_event_check = 0.0
        self._tpdos = self._rpdos = None       # cached PDO layouts (None: rebuild)
        self.reset_communication()

    # ---------------------------------------------------------------------------- NMT and SDO
    def reset_communication(self):
        """Default PDO set, pre-operational, boot-up message (NMT reset communication)."""
        for n in range(co.PDO_RECORDS):
            self.od[(co.RPDO_COMMUNICATION + n, co.PDO_COB_ID)] = (
                co.RPDO_BASE[n] + self.node_id) | COB_ID_INVALID
            self.od[(co.TPDO_COMMUNICATION + n, co.PDO_COB_ID)] = (
                co.TPDO_BASE[n] + self.node_id) | COB_ID_INVALID
            self.od[(co.RPDO_MAPPING + n, 0)] = self.od[(co.TPDO_MAPPING + n, 0)] = 0
        self._pending_rpdo.clear()
        self._event_sent.clear()
        self._tpdos = self._rpdos = None
        self.nmt_state = co.PRE_OPERATIONAL
        if self.power == p402.PowerState.NOT_READY_TO_SWITCH_ON:
            self.power = p402.PowerState.SWITCH_ON_DISABLED
        self._publish_statusword()
        self._emit(co.HEARTBEAT_BASE + self.node_id, bytes((co.BOOT_UP,)))

    def on_nmt(self, command):
        """Apply an NMT command addressed to this node (or to all)."""
        if command == co.NMT_START:
            self.nmt_state = co.OPERATIONAL
        elif command == co.NMT_STOP:
            self.nmt_state = co.STOPPED
        elif command == co.NMT_PRE_OPERATIONAL:
            self.nmt_state = co.PRE_OPERATIONAL
        elif command in (co.NMT_RESET_COMMUNICATION, co.NMT_RESET_NODE):
            self.reset_communication()
        # Other NMT commands do not concern the drive.

    def on_sdo(self, data):
        """Serve one SDO request (expedited only)."""
        if self.nmt_state == co.STOPPED:
            return
        try:
            kind, index, subindex, raw = co.decode_sdo_request(data)
        except co.FrameError:
            index, subindex = int.from_bytes(bytes(data[1:3]).ljust(2, b'\0'), 'little'), (
                data[3] if len(data) > 3 else 0)
            return self._emit(co.SDO_TX_BASE + self.node_id,
                              co.sdo_abort(index, subindex, co.ABORT_COMMAND))
        key = (index, subindex)
        reply = co.SDO_TX_BASE + self.node_id
        if key not in _TABLE:
            return self._emit(reply, co.sdo_abort(index, subindex, co.ABORT_NO_OBJECT))
        size, signed = _TABLE[key]
        if kind == 'upload':
            raw = (self.od[key] & ((1 << 8 * size) - 1)).to_bytes(size, 'little')
            return self._emit(reply, co.sdo_upload_response(index, subindex, raw))
        if key in _READ_ONLY:
            return self._emit(reply, co.sdo_abort(index, subindex, co.ABORT_READ_ONLY))
        if len(raw) != size:
            return self._emit(reply, co.sdo_abort(index, subindex, co.ABORT_LENGTH))
        value = int.from_bytes(raw, 'little', signed=signed)
        problem = self._check_write(key, value)
        if problem:
            return self._emit(reply, co.sdo_abort(index, subindex, problem))
        self.od[key] = value
        if co.RPDO_COMMUNICATION <= index < co.PDO_PARAMETERS_END:
            self._tpdos = self._rpdos = None
        if key == p402.MODES_OF_OPERATION[:2]:
            self.od[p402.MODES_DISPLAY[:2]] = value      # the switch is immediate here
        if key == p402.CONTROLWORD[:2]:
            self._apply_controlword(value)
            self._publish_statusword()
        self._emit(reply, co.sdo_download_response(index, subindex))

    def _check_write(self, key, value):
        index, subindex = key
        if key == p402.MODES_OF_OPERATION[:2] and modes.by_code(value) is None:
            return co.ABORT_RANGE
        if key == p402.HOMING_METHOD[:2] and value not in (0, p402.HOMING_CURRENT_POSITION):
            return co.ABORT_RANGE
        rpdo_map = co.RPDO_MAPPING <= index < co.RPDO_MAPPING + co.PDO_RECORDS
        if rpdo_map or co.TPDO_MAPPING <= index < co.TPDO_MAPPING + co.PDO_RECORDS:
            # Mapping may change only while the PDO is disabled (CiA 301).
            comm = (co.RPDO_COMMUNICATION if rpdo_map else co.TPDO_COMMUNICATION) + (
                index & 0xF)
            if not self.od[(comm, co.PDO_COB_ID)] & COB_ID_INVALID:
                return co.ABORT_STATE
            if subindex == 0:
                entries = [unpack_mapping_entry(self.od[(index, s)]) for s in range(1, value + 1)]
                if value > 8 or any((i, s) not in _TABLE or _TABLE[(i, s)][0] != n
                                    for i, s, n in entries):
                    return co.ABORT_RANGE
                if sum(n for _, _, n in entries) > 8:
                    return co.ABORT_LENGTH
        return 0

    # --------------------------------------------------------------------------------- PDOs
    def _mapping(self, base, n):
        count = self.od[(base + n, 0)]
        objects = []
        for sub in range(1, count + 1):
            index, subindex, _ = unpack_mapping_entry(self.od[(base + n, sub)])
            objects.append((index, subindex) + _TABLE[(index, subindex)])
        return objects

    def on_rpdo(self, n, data):
        """Store an RPDO: synchronous, it takes effect at the next SYNC."""
        if self._rpdos is None:
            self._rpdos = {}
            for k in range(co.PDO_RECORDS):
                objects = self._mapping(co.RPDO_MAPPING, k)
                if not self.od[(co.RPDO_COMMUNICATION + k, co.PDO_COB_ID)] & COB_ID_INVALID and (
                        objects):
                    self._rpdos[k] = (objects, pdo_struct(objects))
        if self.nmt_state != co.OPERATIONAL or n not in self._rpdos:
            return      # not operational, or not a configured PDO: CiA 301 ignores it
        objects, layout = self._rpdos[n]
        if len(data) != layout.size:
            return      # a real drive would send EMCY_PDO_LENGTH here
        for obj, value in zip(objects, layout.unpack(bytes(data)), strict=True):
            self._pending_rpdo[obj[:2]] = value

    def on_sync(self, now):
        """SYNC: apply the received RPDOs, step the motor, send the TPDOs."""
        for key, value in self._pending_rpdo.items():
            self.od[key] = value
        controlword = self._pending_rpdo.get(p402.CONTROLWORD[:2])
        self._pending_rpdo.clear()
        if controlword is not None:
            self._apply_controlword(controlword)
        mantissa = self.od[p402.INTERPOLATION_PERIOD[:2]]
        dt = mantissa * 10.0 ** self.od[p402.INTERPOLATION_EXPONENT[:2]] if mantissa else 0.004
        self._step_motor(dt)
        self._publish_statusword()
        self.send_tpdos(now, SYNCHRONOUS)
        self.send_tpdos(now, ON_CHANGE)

    def _tpdo_layouts(self):
        """(number, COB-ID, objects, struct, transmission, event timer [s]) of valid TPDOs.

        Rebuilt only after the master changed a PDO object.
        """
        if self._tpdos is None:
            self._tpdos = []
            for n in range(co.PDO_RECORDS):
                comm = co.TPDO_COMMUNICATION + n
                cob = self.od[(comm, co.PDO_COB_ID)]
                objects = self._mapping(co.TPDO_MAPPING, n)
                if not cob & COB_ID_INVALID and objects:
                    self._tpdos.append((n, cob & co.COB_ID_MASK, objects, pdo_struct(objects),
                                        self.od[(comm, co.PDO_TRANSMISSION_TYPE)],
                                        self.od[(comm, co.PDO_EVENT_TIMER)] / 1000.0))
        return self._tpdos

    def send_tpdos(self, now, transmission):
        """Send the TPDOs of one transmission type.

        On-change ones only when their data changed or their event timer ran out.
        """
        if self.nmt_state != co.OPERATIONAL:
            return
        for n, cob, objects, layout, kind, timer in self._tpdo_layouts():
            if kind != transmission:
                continue
            data = layout.pack(*(self.od[o[:2]] for o in objects))
            if transmission == ON_CHANGE:
                last, when = self._event_sent.get(n, (None, -1e9))
                if data == last and not (timer and now - when >= timer):
                    continue
                self._event_sent[n] = (data, now)
            self._emit(cob, data)

    def event_due(self, now):
        """Heartbeat and on-change TPDOs whose time has come (called by the serving loop)."""
        self.heartbeat_due(now)
        if now >= self._next_event_check:
            self._next_event_check = now + 0.01
            self.send_tpdos(now, ON_CHANGE)

    # ------------------------------------------------------------------------------ CiA 402
    def _apply_controlword(self, word):
        before = self.power
        self.power = p402.apply_controlword(self.power, word, self._last_controlword)
        if before == p402.PowerState.FAULT and self.power != before:
            self.od[p402.ERROR_CODE[:2]] = self.od[co.ERROR_REGISTER[:2]] = 0
            self._emit(co.EMCY_BASE + self.node_id, co.emcy(co.EMCY_ERROR_RESET, 0))
        if self.power == p402.PowerState.OPERATION_ENABLED and (
                before != p402.PowerState.OPERATION_ENABLED):
            # Enabling holds where the motor is: no jump to a stale target.
            self.setpoint = self.position
        rising = bool(word & p402.CW_NEW_SETPOINT and not self._last_controlword
                      & p402.CW_NEW_SETPOINT) and self.power == p402.PowerState.OPERATION_ENABLED
        if not word & p402.CW_NEW_SETPOINT:
            self.setpoint_acknowledged = False
        code = self.od[p402.MODES_OF_OPERATION[:2]]
        self._mode().on_controlword(self, word, rising)
        self._last_controlword = word
        self.od[p402.MODES_DISPLAY[:2]] = code

    def _mode(self):
        # The code was checked when written (0x6060 accepts registered modes only); 0 before.
        return modes.by_code(self.od[p402.MODES_OF_OPERATION[:2]]) or _NO_MODE

    def clamp(self, target):
        """A position [counts] limited to the software limits (0x607D)."""
        low, high = self.od[p402.SOFT_LIMIT_MIN[:2]], self.od[p402.SOFT_LIMIT_MAX[:2]]
        return float(min(max(target, low), high))

    def _step_motor(self, dt):
        if self.power == p402.PowerState.FAULT_REACTION_ACTIVE:
            self.power = p402.PowerState.FAULT   # the reaction (motor braked) ends this cycle
        vmax = float(self.od[p402.MAX_PROFILE_VELOCITY[:2]])
        if self.power == p402.PowerState.OPERATION_ENABLED:
            self.velocity = max(-vmax, min(vmax, self._mode().motor_velocity(self, dt)))
        elif self.power == p402.PowerState.QUICK_STOP_ACTIVE:
            decel = float(self.od[p402.QUICK_STOP_DECELERATION[:2]]) * dt
            self.velocity = math.copysign(max(0.0, abs(self.velocity) - decel), self.velocity)
        else:
            self.velocity = 0.0      # power stage off: the brake holds the motor
        self.position += self.velocity * dt
        self.od[p402.POSITION_ACTUAL[:2]] = int(round(self.position))
        self.od[p402.VELOCITY_ACTUAL[:2]] = int(round(self.velocity))

    def profile_velocity(self, dt):
        """PP: trapezoidal velocity towards the set-point with 0x6081 and 0x6083."""
        error = self.setpoint - self.position
        vmax = float(self.od[p402.PROFILE_VELOCITY[:2]])
        accel = max(1.0, float(self.od[p402.PROFILE_ACCELERATION[:2]]))
        brake = math.sqrt(2 * accel * abs(error))
        wanted = math.copysign(min(vmax, brake), error)
        change = max(-accel * dt, min(accel * dt, wanted - self.velocity))
        if abs(error) < 0.5 and abs(self.velocity) <= accel * dt:
            return 0.0
        return self.velocity + change

    def _publish_statusword(self):
        extra = 0
        if self.power == p402.PowerState.OPERATION_ENABLED:
            if abs(self.setpoint - self.position) < 1.0 and abs(self.velocity) < 1.0:
                extra |= p402.SW_TARGET_REACHED
            extra |= self._mode().status_bits(self)
        self.od[p402.STATUSWORD[:2]] = p402.statusword(self.power, extra)

    # ------------------------------------------------------------------ faults and heartbeat
    def inject_fault(self, error_code=co.EMCY_OVER_CURRENT, register=co.ERROR_REGISTER_CURRENT):
        """A drive fault: fault reaction, then FAULT, with an EMCY frame carrying the code."""
        self.power = p402.PowerState.FAULT_REACTION_ACTIVE
        self.od[p402.ERROR_CODE[:2]], self.od[co.ERROR_REGISTER[:2]] = error_code, register
        self._publish_statusword()
        self._emit(co.EMCY_BASE + self.node_id, co.emcy(error_code, register))
        self.send_tpdos(time.monotonic(), ON_CHANGE)

    def heartbeat_due(self, now):
        """Send the producer heartbeat when its period (0x1017, ms) has passed."""
        period = self.od[co.PRODUCER_HEARTBEAT_TIME[:2]] / 1000.0
        if period <= 0 or now < self._next_heartbeat or self.heartbeat_lost:
            return
        self._next_heartbeat = now + period
        self._emit(co.HEARTBEAT_BASE + self.node_id, bytes((self.nmt_state,)))

    def _emit(self, arbitration_id, data):
        if not self.silent:
            self._send(arbitration_id, data)


class DriveEmulation:
    """The emulated drives of one bus, served by a thread of this process.

    Parameters
    ----------
    channel : str
        python-can ``virtual`` channel shared with the master's bus.
    node_ids : sequence of int
    positions : sequence of int, optional
        Initial motor positions [counts].
    """

    def __init__(self, channel, node_ids, positions=None, interface='virtual', **drive_args):
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
        self._lock = threading.Lock()
        positions = positions if positions is not None else [0] * len(node_ids)
        self.drives = {nid: EmulatedDrive(nid, self._send, pos, **drive_args)
                       for nid, pos in zip(node_ids, positions, strict=True)}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name='dsbeam-drive-emulation',
                                        daemon=True)
        self._thread.start()

    def _send(self, arbitration_id, data):
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                      is_extended_id=False), timeout=0.01)
        except can.CanError:
            pass    # a drive cannot do more than try: the master sees the missing frame

    def _serve(self):
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.005)
            except can.CanError:
                break
            now = time.monotonic()
            with self._lock:
                if msg is not None:
                    self._dispatch(msg, now)
                for drive in self.drives.values():
                    drive.event_due(now)

    def _dispatch(self, msg, now):
        cob = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        if cob == co.NMT_ID:
            if len(msg.data) != 2:
                return
            command, target = msg.data[0], msg.data[1]
            for nid, drive in self.drives.items():
                if target in (0, nid) and not drive.silent:
                    drive.on_nmt(command)
            return
        if cob == co.SYNC_ID:
            for drive in self.drives.values():
                if not drive.silent:
                    drive.on_sync(now)
            return
        function, nid = cob & co.COB_FUNCTION_MASK, cob & co.COB_NODE_MASK
        drive = self.drives.get(nid)
        if drive is None or drive.silent:
            return          # not ours (another node's traffic, or our own replies)
        if function == co.SDO_RX_BASE:
            drive.on_sdo(msg.data)
        elif function in co.RPDO_BASE:
            drive.on_rpdo(co.RPDO_BASE.index(function), msg.data)

    def inject_fault(self, node_id, error_code=co.EMCY_OVER_CURRENT):
        """Fault one drive (thread-safe)."""
        with self._lock:
            self.drives[node_id].inject_fault(error_code)

    def set_silent(self, node_id, silent=True):
        """Make a drive lose (or regain) its bus connection (thread-safe)."""
        with self._lock:
            self.drives[node_id].silent = silent

    def set_heartbeat_lost(self, node_id, lost=True):
        """Stop (or resume) one drive's heartbeat only (thread-safe)."""
        with self._lock:
            self.drives[node_id].heartbeat_lost = lost

    def send_raw(self, arbitration_id, data, **flags):
        """Put an arbitrary frame on the bus (malformed-frame and bus-error injection)."""
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, **flags),
                      timeout=0.01)

    def close(self, timeout=1.0):
        """Stop the thread (bounded wait) and release the bus."""
        self._stop.set()
        self._thread.join(timeout)
        self.bus.shutdown()
