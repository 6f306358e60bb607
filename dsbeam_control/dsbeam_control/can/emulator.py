"""Emulated CiA 402 rack drives on a python-can bus (``virtual`` in-process, or ``udp_multicast``).

Each :class:`EmulatedDrive` is a CANopen slave: NMT, an expedited SDO server over its object
dictionary, PDOs mapped by the master, heartbeat producer, EMCY producer, the CiA 402 power state
machine, and cyclic synchronous position (CSP), profile position (PP) and homing (method 37)
modes driving a motor model (velocity-limited first-order lag, quantised to counts). Fault
injection: a drive fault with its EMCY code, a silent drive (no frames at all: a lost drive).

:class:`DriveEmulation` runs the drives of one bus in a thread of the caller's process: on
python-can's ``virtual`` bus beside the master (unit tests, ``emulate:=true``), or on
``udp_multicast`` in a process of their own (``can_drives``, ``drives.py``), as real devices.
"""

import math
import threading
import time

import can

from ..controller.loop import checked_priority, set_realtime_priority
from . import cia402 as p402
from . import modes
from . import protocol as co
from .dictionary import drive_dictionary
from .pdo import ON_CHANGE, pdo_struct, unpack_mapping_entry

_NO_MODE = modes.DriveMode()     # no mode of operation set yet: the motor is held
_PS = p402.PowerState
_BRAKING = (_PS.QUICK_STOP_ACTIVE, _PS.FAULT_REACTION_ACTIVE)
_MAX_PDO_BITS = 64
FROZEN_GAP = 0.05       # [s] a serving loop this late was not scheduled (its poll is 5 ms)
_SYNCHRONOUS_TYPES = range(0, 241)       # 0: acyclic synchronous, 1..240: every n-th SYNC
_TRANSMISSION_TYPES = set(_SYNCHRONOUS_TYPES) | set(co.EVENT_DRIVEN_TYPES)


class EmulatedDrive:
    """One emulated CiA 402 servo drive (a CANopen slave).

    Parameters
    ----------
    node_id : int
    send : callable
        ``send(arbitration_id, data)`` puts a frame on the bus.
    position : float
        Initial motor position [counts].
    max_velocity : float
        The drive's own velocity limit (0x607F power-on value) [counts/s].
    lag : float
        Time constant of the position loop [s].
    rpdos, tpdos : int
        PDO parameter records the drive has (1 to 4 each).
    run_on : bool
        With no SYNC for two periods the motor runs on in steps of the period, as a real one
        does (True); or it waits for the next SYNC (False: a test that steps the bus and
        counts SYNCs, whatever the scheduling of its thread).
    on_event : callable, optional
        ``on_event(drive, event, now, detail)`` for what a log of the device would show:
        boot-up, reset node, a lost master, power state changes, standstill after braking.
    """

    def __init__(self, node_id, send, position=0, max_velocity=2.0e5, lag=0.002, rpdos=4,
                 tpdos=4, run_on=True, on_event=None):
        self.node_id = co.check_node_id(node_id)
        self.run_on = bool(run_on)
        self._send = send
        self._on_event = on_event
        self.lag = lag
        self.dictionary = drive_dictionary(node_id, rpdos, tpdos)
        self.entries = self.dictionary.entries
        # The drive's own settings are its power-on application values.
        self._application = {p402.MAX_PROFILE_VELOCITY[:2]: int(max_velocity),
                             p402.PROFILE_VELOCITY[:2]: int(max_velocity / 4),
                             p402.PROFILE_ACCELERATION[:2]: int(max_velocity * 10),
                             p402.PROFILE_DECELERATION[:2]: int(max_velocity * 10),
                             p402.QUICK_STOP_DECELERATION[:2]: int(max_velocity * 50)}
        self.position = float(position)        # motor position [counts]
        self.velocity = 0.0                    # [counts/s]
        self.silent = False                    # no frames at all: a lost drive
        self.heartbeat_lost = False            # PDOs continue, heartbeats stop
        self.nmt_state = None
        self.power = _PS.NOT_READY_TO_SWITCH_ON
        self._reported_power = None
        self._standstill_reported = False
        self._pending_rpdo = {}
        self._last_controlword = 0
        # Mode state (modes.py reads and writes these): the set-point being moved to, whether a
        # PP set-point was acknowledged, whether homing is done.
        self.setpoint = self.position
        self.setpoint_acknowledged = False
        self.homed = False
        self._next_heartbeat = 0.0
        self._event_sent = {}                  # TPDO number -> (data, time) last sent on change
        self._sync_count = {}                  # TPDO number -> SYNCs since it was last sent
        self._next_event_check = 0.0
        self._tpdos = self._rpdos = None       # cached PDO layouts (None: rebuild)
        self._master_seen = None               # consumer heartbeat: last one from the master
        self._last_step = time.monotonic()     # the motor model's time [s]
        self.od = {}
        self.reset_node()

    # ---------------------------------------------------------------------------- NMT and SDO
    def reset_node(self):
        """NMT reset node (and power-on): every object to its power-on value, power stage off."""
        self.od = self.dictionary.defaults()
        self.od.update(self._application)
        if self.power != _PS.NOT_READY_TO_SWITCH_ON:
            self._event('reset node')
        self.power = _PS.SWITCH_ON_DISABLED     # the brake holds the motor
        self._report_power()
        self.velocity, self.setpoint = 0.0, self.position
        self.homed = self.setpoint_acknowledged = False
        self._last_controlword = 0
        self._reset_communication_objects()

    def reset_communication(self):
        """NMT reset communication: communication objects (0x1000..0x1FFF) to power-on values.

        Then pre-operational and a boot-up message; the drive itself goes on.
        """
        if self.power == _PS.OPERATION_ENABLED:
            self._abort_connection('reset communication')
        self._reset_communication_objects()

    def _reset_communication_objects(self):
        self.od.update(self.dictionary.defaults(0x1000, 0x1FFF))
        self._pending_rpdo.clear()
        self._event_sent.clear()
        self._sync_count.clear()
        self._tpdos = self._rpdos = None
        self._master_seen = None
        self.nmt_state = co.PRE_OPERATIONAL
        self._publish_statusword()
        self._emit(co.HEARTBEAT_BASE + self.node_id, bytes((co.BOOT_UP,)))
        self._event('boot-up')

    def receive(self, cob, data, now):
        """One standard frame from the bus: what concerns this drive of it."""
        function, nid = cob & co.COB_FUNCTION_MASK, cob & co.COB_NODE_MASK
        if cob == co.NMT_ID:
            if len(data) == 2 and data[1] in (0, self.node_id):
                self.on_nmt(data[0])
        elif cob == co.SYNC_ID:
            self.on_sync(now)
        elif function == co.HEARTBEAT_BASE:          # the master's, for the consumer
            if len(data) == 1:
                self.on_heartbeat(nid, data[0] & 0x7F, now)
        elif cob == co.SDO_RX_BASE + self.node_id:
            self.on_sdo(data)
        else:
            self.on_rpdo(cob, data, now)             # by the RPDOs' configured COB-IDs

    def on_nmt(self, command):
        """Apply an NMT command addressed to this node (or to all)."""
        if command == co.NMT_START:
            self.nmt_state = co.OPERATIONAL
        elif command == co.NMT_STOP:
            if self.power == _PS.OPERATION_ENABLED:
                self._abort_connection('NMT stopped')
            self.nmt_state = co.STOPPED
        elif command == co.NMT_PRE_OPERATIONAL:
            self.nmt_state = co.PRE_OPERATIONAL
        elif command == co.NMT_RESET_COMMUNICATION:
            self.reset_communication()
        elif command == co.NMT_RESET_NODE:
            self.reset_node()
        # Other NMT commands do not concern the drive.

    def on_sdo(self, data):
        """Serve one SDO request (expedited only); a client's abort gets no answer."""
        if self.nmt_state == co.STOPPED:
            return
        reply = co.SDO_TX_BASE + self.node_id
        try:
            kind, index, subindex, raw, sized = co.decode_sdo_request(data)
        except co.FrameError:
            index, subindex = int.from_bytes(bytes(data[1:3]).ljust(2, b'\0'), 'little'), (
                data[3] if len(data) > 3 else 0)
            return self._emit(reply, co.sdo_abort(index, subindex, co.ABORT_COMMAND))
        if kind == 'abort':
            return      # CiA 301: an abort is not confirmed
        key = (index, subindex)
        entry = self.entries.get(key)
        if entry is None:
            code = co.ABORT_NO_SUBINDEX if self.dictionary.has_object(index) else (
                co.ABORT_NO_OBJECT)
            return self._emit(reply, co.sdo_abort(index, subindex, code))
        if kind == 'upload':
            raw = (self.od[key] & ((1 << 8 * entry.size) - 1)).to_bytes(entry.size, 'little')
            return self._emit(reply, co.sdo_upload_response(index, subindex, raw))
        self._emit(reply, self._download(key, entry, raw, sized))

    def _download(self, key, entry, raw, sized):
        """Write one object for an SDO download; the answer's data (a confirmation or abort)."""
        index, subindex = key
        if not entry.writable:
            return co.sdo_abort(index, subindex, co.ABORT_READ_ONLY)
        if sized and len(raw) != entry.size:
            return co.sdo_abort(index, subindex, co.ABORT_LENGTH)
        value = int.from_bytes(raw[:entry.size], 'little', signed=entry.signed)
        problem = self._check_write(key, value)
        if problem:
            return co.sdo_abort(index, subindex, problem)
        self.od[key] = value
        if co.RPDO_COMMUNICATION <= index < co.PDO_PARAMETERS_END:
            self._tpdos = self._rpdos = None
        if key == p402.MODES_OF_OPERATION[:2]:
            self.od[p402.MODES_DISPLAY[:2]] = value      # the switch is immediate here
        if key == co.CONSUMER_HEARTBEAT_TIME[:2]:
            self._master_seen = None                     # armed by the next heartbeat
        if key == p402.CONTROLWORD[:2]:
            self._apply_controlword(value)
            self._publish_statusword()
        return co.sdo_download_response(index, subindex)

    def _check_write(self, key, value):
        """The abort code refusing ``value`` for ``key``, or 0."""
        index, subindex = key
        ranges = {p402.QUICK_STOP_OPTION[:2]: p402.QUICK_STOP_OPTIONS,
                  p402.ABORT_CONNECTION_OPTION[:2]: range(0, 4),
                  p402.FAULT_REACTION_OPTION[:2]: range(0, 3),
                  (co.ERROR_BEHAVIOUR, 1): range(0, 3),
                  p402.HOMING_METHOD[:2]: (0, p402.HOMING_CURRENT_POSITION)}
        if key in ranges and value not in ranges[key]:
            return co.ABORT_RANGE
        if key == p402.MODES_OF_OPERATION[:2] and modes.by_code(value) is None:
            return co.ABORT_RANGE
        pdo = self._pdo_of(index)
        if pdo is None:
            return 0
        direction, n, mapping = pdo
        comm = (co.RPDO_COMMUNICATION if direction == 'rx' else co.TPDO_COMMUNICATION) + n
        valid = not self.od[(comm, co.PDO_COB_ID)] & co.COB_ID_INVALID
        if not mapping:
            return self._check_communication(direction, subindex, value, comm, valid)
        # Mapping may change only while the PDO does not exist (CiA 301: bit 31 of its COB-ID).
        if valid:
            return co.ABORT_STATE
        if subindex == 0:
            if value > 8:
                return co.ABORT_VALUE_HIGH
            return self._check_mapping(direction, [self.od[(index, s)]
                                                   for s in range(1, value + 1)])
        if self.od[(index, 0)]:
            return co.ABORT_UNSUPPORTED_ACCESS     # clear the count first (CiA 301 order)
        entries = [self.od[(index, s)] for s in range(1, subindex)] + [value]
        return self._check_mapping(direction, [e for e in entries if e])

    def _check_communication(self, direction, subindex, value, comm, valid):
        if subindex == co.PDO_COB_ID:
            if value & 0x20000000:
                return co.ABORT_RANGE            # 29-bit identifiers: not on this drive
            same = (value & co.COB_ID_MASK) == (self.od[(comm, co.PDO_COB_ID)] & co.COB_ID_MASK)
            if valid and not value & co.COB_ID_INVALID and not same:
                return co.ABORT_RANGE            # a valid PDO's identifier cannot change
        if subindex == co.PDO_TRANSMISSION_TYPE:
            if value not in _TRANSMISSION_TYPES:
                return co.ABORT_RANGE            # 241..253: reserved or remote-request only
        return 0

    def _check_mapping(self, direction, values):
        bits = 0
        for value in values:
            index, subindex, size = unpack_mapping_entry(value)
            entry = self.entries.get((index, subindex))
            if entry is None or entry.pdo != direction or value & 0xFF != entry.size * 8:
                return co.ABORT_NOT_MAPPABLE
            bits += entry.size * 8
        return co.ABORT_MAPPING_LENGTH if bits > _MAX_PDO_BITS else 0

    def _pdo_of(self, index):
        """('rx' or 'tx', PDO number, is mapping) of a PDO parameter index, or None."""
        for base, direction, mapping in ((co.RPDO_COMMUNICATION, 'rx', False),
                                         (co.RPDO_MAPPING, 'rx', True),
                                         (co.TPDO_COMMUNICATION, 'tx', False),
                                         (co.TPDO_MAPPING, 'tx', True)):
            if base <= index < base + co.PDO_RECORDS:
                return direction, index - base, mapping
        return None

    # --------------------------------------------------------------------------------- PDOs
    def _mapping(self, base, n):
        objects = []
        for sub in range(1, self.od[(base + n, 0)] + 1):
            index, subindex, _ = unpack_mapping_entry(self.od[(base + n, sub)])
            entry = self.entries[(index, subindex)]
            objects.append((index, subindex, entry.size, entry.signed))
        return objects

    def _rpdo_layouts(self):
        if self._rpdos is None:
            self._rpdos = {}
            for k in range(self.dictionary.rpdos):
                comm = co.RPDO_COMMUNICATION + k
                objects = self._mapping(co.RPDO_MAPPING, k)
                cob = self.od[(comm, co.PDO_COB_ID)]
                if not cob & co.COB_ID_INVALID and objects:
                    self._rpdos[cob & co.COB_ID_MASK] = (
                        objects, pdo_struct(objects),
                        self.od[(comm, co.PDO_TRANSMISSION_TYPE)] in co.EVENT_DRIVEN_TYPES)
        return self._rpdos

    def on_rpdo(self, cob, data, now=None):
        """An RPDO: event-driven ones (type 254, 255) act now, synchronous ones at the SYNC."""
        layout = self._rpdo_layouts().get(cob)
        if self.nmt_state != co.OPERATIONAL or layout is None:
            return      # not operational, or not a configured PDO: CiA 301 ignores it
        objects, packing, event_driven = layout
        if len(data) != packing.size:
            self.od[co.ERROR_REGISTER[:2]] |= co.ERROR_REGISTER_COMMUNICATION
            return self._emit(co.EMCY_BASE + self.node_id, co.emcy(
                co.EMCY_PDO_LENGTH, self.od[co.ERROR_REGISTER[:2]]))
        values = dict(zip((o[:2] for o in objects), packing.unpack(bytes(data)), strict=True))
        if not event_driven:
            self._pending_rpdo.update(values)
            return
        self.od.update(values)
        if p402.CONTROLWORD[:2] in values:
            self._apply_controlword(values[p402.CONTROLWORD[:2]])
        if p402.MODES_OF_OPERATION[:2] in values:
            self.od[p402.MODES_DISPLAY[:2]] = values[p402.MODES_OF_OPERATION[:2]]
        self._publish_statusword()
        self.send_tpdos(time.monotonic() if now is None else now, ON_CHANGE)

    def on_sync(self, now):
        """SYNC: apply the synchronous RPDOs, step the motor, send the TPDOs."""
        controlword = self._pending_rpdo.get(p402.CONTROLWORD[:2])
        self.od.update(self._pending_rpdo)
        self._pending_rpdo.clear()
        if controlword is not None:
            self._apply_controlword(controlword)
        self._step_motor(self._period(), now)
        self._last_step = now
        self._publish_statusword()
        self.send_tpdos(now, 'sync')
        self.send_tpdos(now, ON_CHANGE)

    def _tpdo_layouts(self):
        """(number, COB-ID, objects, struct, transmission, event timer [s]) of valid TPDOs.

        Rebuilt only after the master changed a PDO object.
        """
        if self._tpdos is None:
            self._tpdos = []
            for n in range(self.dictionary.tpdos):
                comm = co.TPDO_COMMUNICATION + n
                cob = self.od[(comm, co.PDO_COB_ID)]
                objects = self._mapping(co.TPDO_MAPPING, n)
                if not cob & co.COB_ID_INVALID and objects:
                    self._tpdos.append((n, cob & co.COB_ID_MASK, objects, pdo_struct(objects),
                                        self.od[(comm, co.PDO_TRANSMISSION_TYPE)],
                                        self.od[(comm, co.PDO_EVENT_TIMER)] / 1000.0))
        return self._tpdos

    def send_tpdos(self, now, transmission):
        """Send the TPDOs due.

        At a SYNC (``'sync'``) the synchronous ones, else the event-driven ones whose data
        changed or whose event timer ran out.
        """
        if self.nmt_state != co.OPERATIONAL:
            return
        for n, cob, objects, layout, kind, timer in self._tpdo_layouts():
            event_driven = kind in co.EVENT_DRIVEN_TYPES
            if event_driven == (transmission == 'sync'):
                continue
            data = layout.pack(*(self.od[o[:2]] for o in objects))
            if event_driven or kind == 0:          # on change (type 0: at the SYNC)
                last, when = self._event_sent.get(n, (None, -1e9))
                if data == last and not (event_driven and timer and now - when >= timer):
                    continue
                self._event_sent[n] = (data, now)
            else:                                  # every kind-th SYNC
                count = self._sync_count.get(n, 0) + 1
                self._sync_count[n] = count % kind
                if count < kind:
                    continue
            self._emit(cob, data)

    def _period(self):
        """The interpolation period (0x60C2) [s]; 4 ms before the master set one."""
        mantissa = self.od[p402.INTERPOLATION_PERIOD[:2]]
        return mantissa * 10.0 ** self.od[p402.INTERPOLATION_EXPONENT[:2]] if mantissa else 0.004

    def event_due(self, now):
        """Heartbeat, consumer heartbeat, on-change TPDOs, and the motor without SYNCs.

        A real motor does not wait for the bus: with no SYNC for two periods (a lost master)
        it runs on in steps of the period, on the last set-point (CSV: at the last velocity).
        """
        period = self._period()
        if self.run_on and now - self._last_step > 2 * period:
            while now - self._last_step > period:
                self._last_step += period
                self._step_motor(period, self._last_step)
            self._publish_statusword()
        self.heartbeat_due(now)
        self._consumer_due(now)
        if now >= self._next_event_check:
            self._next_event_check = now + 0.01
            self.send_tpdos(now, ON_CHANGE)

    def thaw(self, frozen):
        """The emulation was frozen for ``frozen`` seconds: the consumer did not see them."""
        if self._master_seen is not None:
            self._master_seen += frozen

    # ----------------------------------------------------------------- heartbeat consumer
    def on_heartbeat(self, node_id, state, now):
        """A heartbeat of another node: the monitored master's (0x1016) rearms the monitor."""
        master, period = self._consumer()
        if period and node_id == master and state != co.BOOT_UP:
            self._master_seen = now

    def _consumer(self):
        value = self.od[co.CONSUMER_HEARTBEAT_TIME[:2]]
        return value >> 16 & 0x7F, (value & 0xFFFF) / 1000.0

    def _consumer_due(self, now):
        master, period = self._consumer()
        if not period or self._master_seen is None or now - self._master_seen <= period:
            return
        # Heartbeat event (CiA 301): EMCY, the error behaviour, then CiA 402's reaction.
        silent_for = now - self._master_seen
        self._master_seen = None          # monitoring starts again with the next heartbeat
        self.od[co.ERROR_REGISTER[:2]] |= co.ERROR_REGISTER_COMMUNICATION
        self._emit(co.EMCY_BASE + self.node_id, co.emcy(co.EMCY_HEARTBEAT,
                                                         self.od[co.ERROR_REGISTER[:2]]))
        self._event('master lost', now, 'node %d silent for %.3f s (consumer time %.3f s)'
                    % (master, silent_for, period))
        self._abort_connection('heartbeat of node %d lost' % master)
        behaviour = self.od[(co.ERROR_BEHAVIOUR, 1)]
        if self.nmt_state == co.OPERATIONAL and behaviour != 1:
            self.nmt_state = co.STOPPED if behaviour == 2 else co.PRE_OPERATIONAL

    def _abort_connection(self, why):
        """CiA 402 0x6007: what the drive does when its master is gone."""
        option = self.od.get(p402.ABORT_CONNECTION_OPTION[:2], p402.ABORT_CONNECTION_FAULT)
        if option == p402.ABORT_CONNECTION_FAULT:
            self.inject_fault(co.EMCY_HEARTBEAT, co.ERROR_REGISTER_COMMUNICATION)
        elif option == p402.ABORT_CONNECTION_DISABLE_VOLTAGE:
            self._apply_controlword(p402.CW_DISABLE_VOLTAGE)
        elif option == p402.ABORT_CONNECTION_QUICK_STOP:
            self._apply_controlword(p402.CW_QUICK_STOP)
        self._publish_statusword()

    # ------------------------------------------------------------------------------ CiA 402
    def _apply_controlword(self, word):
        before = self.power
        self.power = p402.apply_controlword(self.power, word, self._last_controlword)
        if before == _PS.FAULT and self.power != before:
            self.od[p402.ERROR_CODE[:2]] = self.od[co.ERROR_REGISTER[:2]] = 0
            self._emit(co.EMCY_BASE + self.node_id, co.emcy(co.EMCY_ERROR_RESET, 0))
        if self.power == _PS.OPERATION_ENABLED and before != _PS.OPERATION_ENABLED:
            # Enabling holds where the motor is: no jump to a stale target.
            self.setpoint = self.position
        if self.power == _PS.QUICK_STOP_ACTIVE and before != _PS.QUICK_STOP_ACTIVE and (
                self.od[p402.QUICK_STOP_OPTION[:2]] == p402.QUICK_STOP_DISABLE):
            self.power = _PS.SWITCH_ON_DISABLED      # option 0: power off at once, no ramp
        rising = bool(word & p402.CW_NEW_SETPOINT and not self._last_controlword
                      & p402.CW_NEW_SETPOINT) and self.power == _PS.OPERATION_ENABLED
        if not word & p402.CW_NEW_SETPOINT:
            self.setpoint_acknowledged = False
        code = self.od[p402.MODES_OF_OPERATION[:2]]
        self._mode().on_controlword(self, word, rising)
        self._last_controlword = word
        self.od[p402.MODES_DISPLAY[:2]] = code
        self._report_power()

    def _mode(self):
        # The code was checked when written (0x6060 accepts registered modes only); 0 before.
        return modes.by_code(self.od[p402.MODES_OF_OPERATION[:2]]) or _NO_MODE

    def clamp(self, target):
        """A position [counts] limited to the software limits (0x607D)."""
        low, high = self.od[p402.SOFT_LIMIT_MIN[:2]], self.od[p402.SOFT_LIMIT_MAX[:2]]
        return float(min(max(target, low), high))

    def _braking_deceleration(self):
        """Deceleration [counts/s^2] of a quick stop or fault reaction; 0: power off at once."""
        if self.power == _PS.QUICK_STOP_ACTIVE:
            option = self.od[p402.QUICK_STOP_OPTION[:2]]
            slow = option in (p402.QUICK_STOP_SLOW_TO_DISABLED, p402.QUICK_STOP_SLOW_AND_HOLD)
        else:
            option = self.od[p402.FAULT_REACTION_OPTION[:2]]
            slow = option == p402.FAULT_REACTION_SLOW_DOWN
        if option == 0:
            return 0.0
        return float(self.od[(p402.PROFILE_DECELERATION if slow
                              else p402.QUICK_STOP_DECELERATION)[:2]])

    def _step_motor(self, dt, now=None):
        vmax = float(self.od[p402.MAX_PROFILE_VELOCITY[:2]])
        if self.power == _PS.OPERATION_ENABLED:
            self.velocity = max(-vmax, min(vmax, self._mode().motor_velocity(self, dt)))
        elif self.power in _BRAKING:
            decel = self._braking_deceleration() * dt
            self.velocity = math.copysign(max(0.0, abs(self.velocity) - decel), self.velocity) if (
                decel) else 0.0
            if self.velocity == 0.0:
                self._brake_done(now)
        else:
            self.velocity = 0.0      # power stage off: the brake holds the motor
        self.position += self.velocity * dt
        self.od[p402.POSITION_ACTUAL[:2]] = int(round(self.position))
        self.od[p402.VELOCITY_ACTUAL[:2]] = int(round(self.velocity))

    def _brake_done(self, now):
        """Braked to a standstill: the fault reaction ends in FAULT, a quick stop by 0x605A."""
        if not self._standstill_reported:
            self._standstill_reported = True
            self._event('standstill', now)
        if self.power == _PS.FAULT_REACTION_ACTIVE:
            self.power = _PS.FAULT
        elif self.od[p402.QUICK_STOP_OPTION[:2]] not in (p402.QUICK_STOP_SLOW_AND_HOLD,
                                                         p402.QUICK_STOP_RAMP_AND_HOLD):
            self.power = _PS.SWITCH_ON_DISABLED
        self.setpoint = self.position
        self._report_power(now)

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
        if self.power == _PS.OPERATION_ENABLED:
            if abs(self.setpoint - self.position) < 1.0 and abs(self.velocity) < 1.0:
                extra |= p402.SW_TARGET_REACHED
            extra |= self._mode().status_bits(self)
        self.od[p402.STATUSWORD[:2]] = p402.statusword(self.power, extra)

    # ------------------------------------------------------------------ faults and heartbeat
    def inject_fault(self, error_code=co.EMCY_OVER_CURRENT, register=co.ERROR_REGISTER_CURRENT):
        """A drive fault: fault reaction (braking by 0x605E), then FAULT, with an EMCY frame."""
        if self.power in (_PS.FAULT, _PS.FAULT_REACTION_ACTIVE):
            return
        self.power = _PS.FAULT_REACTION_ACTIVE
        self.od[p402.ERROR_CODE[:2]], self.od[co.ERROR_REGISTER[:2]] = error_code, register
        self._publish_statusword()
        self._emit(co.EMCY_BASE + self.node_id, co.emcy(error_code, register))
        self.send_tpdos(time.monotonic(), ON_CHANGE)
        self._report_power()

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

    def _report_power(self, now=None):
        if self.power != self._reported_power:
            self._reported_power = self.power
            self._standstill_reported = False       # a new braking reports its standstill
            self._event('power', now, self.power.name)

    def _event(self, name, now=None, detail=''):
        if self._on_event is not None:
            self._on_event(self, name, time.monotonic() if now is None else now, detail)


class DriveEmulation:
    """The emulated drives of one bus, served by a thread of this process.

    Parameters
    ----------
    channel : str
        python-can channel shared with the master's bus (a ``virtual`` channel name, or the
        multicast group of ``udp_multicast``).
    node_ids : sequence of int
    positions : sequence of int, optional
        Initial motor positions [counts].
    interface : str
        python-can interface: ``virtual`` (the master in this process) or ``udp_multicast``
        (the master in another process on this host; see ``can/drives.py``).
    bus_options : dict, optional
        Further python-can bus arguments (``port``, ``hop_limit`` of udp_multicast).
    priority : int
        SCHED_FIFO priority of the serving thread (0: normal scheduling); a device's firmware
        is not held up by its host's other work. ``scheduling`` says what was granted.
    **drive_args
        Passed to every :class:`EmulatedDrive` (``max_velocity``, ``rpdos``, ``on_event`` ...).
    """

    def __init__(self, channel, node_ids, positions=None, interface='virtual', bus_options=None,
                 priority=0, **drive_args):
        self.bus = can.Bus(interface=interface, channel=channel, **(bus_options or {}))
        self._priority = checked_priority(priority)
        self.scheduling = 'normal'
        self._started = threading.Event()
        self._lock = threading.Lock()
        positions = positions if positions is not None else [0] * len(node_ids)
        self.drives = {nid: EmulatedDrive(nid, self._send, pos, **drive_args)
                       for nid, pos in zip(node_ids, positions, strict=True)}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name='dsbeam-drive-emulation',
                                        daemon=True)
        self._thread.start()
        self._started.wait(timeout=1.0)

    def _send(self, arbitration_id, data):
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data,
                                      is_extended_id=False), timeout=0.01)
        except can.CanError:
            pass    # a drive cannot do more than try: the master sees the missing frame

    def _serve(self):
        refused = set_realtime_priority(self._priority)
        if self._priority:
            self.scheduling = refused or 'SCHED_FIFO %d' % self._priority
        self._started.set()
        failures = 0
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.005)
                failures = 0
            except can.CanError:
                failures += 1            # a datagram that is no frame; a dead bus ends it
                if failures >= 50:
                    break
                continue
            now = time.monotonic()
            with self._lock:
                if now - last > FROZEN_GAP:
                    # This process was not scheduled: an emulated device is frozen with it and
                    # sees no time pass (a real one would have seen the master's heartbeats).
                    for drive in self.drives.values():
                        drive.thaw(now - last)
                last = now
                if msg is not None:
                    self._dispatch(msg, now)
                for drive in self.drives.values():
                    drive.event_due(now)

    def _dispatch(self, msg, now):
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        for drive in self.drives.values():
            if not drive.silent:
                drive.receive(msg.arbitration_id, msg.data, now)

    def inject_fault(self, node_id, error_code=co.EMCY_OVER_CURRENT):
        """Fault one drive (thread-safe)."""
        with self._lock:
            self.drives[node_id].inject_fault(error_code)

    def stall(self, seconds):
        """Hold the serving thread for ``seconds`` (its process not scheduled); blocks."""
        with self._lock:
            time.sleep(seconds)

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
