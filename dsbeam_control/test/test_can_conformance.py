"""The emulated drives and the master held to CiA 301 / CiA 402, case by case.

Each case is a rule of the standard that an earlier version broke (issue 21); the frames are
real python-can frames on a private virtual bus, the master and the drives as the driver runs
them.
"""

import os
import time

import can
import numpy as np
import pytest
from can_helpers import Rig, ramp
from dsbeam_control.can import cia402 as p402
from dsbeam_control.can import protocol as co
from dsbeam_control.can.dictionary import EMULATED_PRODUCT_CODE, drive_dictionary
from dsbeam_control.can.master import CanStartupError
from dsbeam_control.drive.state import DriveState
from dsbeam_control.kinematics import RACK_NAMES, rack_lengths_exact

PS = p402.PowerState


def abort_code(rig, call, *args):
    with pytest.raises(co.SdoAbortError) as info:
        call(*args)
    return info.value.code


def test_identity_and_highest_sub_index_of_every_record(rig):
    m = rig.master
    assert m.sdo_read(3, co.VENDOR_ID) == 0
    assert m.sdo_read(3, co.PRODUCT_CODE) == EMULATED_PRODUCT_CODE
    assert m.sdo_read(3, co.SERIAL_NUMBER) == 3
    assert m.identity[3]['product_code'] == EMULATED_PRODUCT_CODE
    for index, highest in ((0x1018, 4), (0x1400, 2), (0x1800, 5), (0x607D, 2), (0x60C2, 2),
                           (0x1016, 1), (0x1029, 1)):
        assert m.sdo_read(1, (index, 0, 1, False)) == highest, hex(index)
    # Sub-index 0 of a record is read-only; of a mapping it is the (writable) count.
    assert abort_code(rig, m.sdo_write, 1, (0x1018, 0, 1, False), 4) == co.ABORT_READ_ONLY


def test_missing_sub_index_and_missing_object_have_their_own_abort_codes(rig):
    m = rig.master
    assert abort_code(rig, m.sdo_read, 2, (0x1018, 7, 4, False)) == co.ABORT_NO_SUBINDEX
    assert abort_code(rig, m.sdo_read, 2, (0x1800, 4, 1, False)) == co.ABORT_NO_SUBINDEX
    assert abort_code(rig, m.sdo_read, 2, (0x2345, 0, 4, False)) == co.ABORT_NO_OBJECT
    assert m.sdo_read_optional(2, (0x1018, 7, 4, False)) is None


def test_a_client_abort_gets_no_answer(rig):
    seen = []
    bus = can.Bus(interface='virtual', channel=rig.channel, receive_own_messages=False)
    try:
        bus.send(can.Message(arbitration_id=0x601, data=co.sdo_abort(0x6041, 0, 0x05040000),
                             is_extended_id=False))
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x581:
                seen.append(bytes(msg.data))
    finally:
        bus.shutdown()
    assert seen == []


def _disable_tpdo4(m, nid=1):
    m.sdo_write(nid, (0x1803, 1, 4, False), 0x480 + nid | co.COB_ID_INVALID)
    m.sdo_write(nid, (0x1A03, 0, 1, False), 0)


def test_mappings_over_64_bits_and_unmappable_objects_are_refused(rig):
    m = rig.master
    _disable_tpdo4(m)
    # Two 32-bit objects fill 64 bits: a third entry is refused when it is written.
    m.sdo_write(1, (0x1A03, 1, 4, False), 0x60640020)
    m.sdo_write(1, (0x1A03, 2, 4, False), 0x606C0020)
    assert abort_code(rig, m.sdo_write, 1, (0x1A03, 3, 4, False),
                      0x60410010) == co.ABORT_MAPPING_LENGTH
    # ... and a count past the 64 bits of the entries written is refused with the same code.
    m.sdo_write(1, (0x1A03, 0, 1, False), 2)
    m.sdo_write(1, (0x1A03, 0, 1, False), 0)
    rig.emulation.drives[1].od[(0x1A03, 3)] = 0x60410010       # forced past the check
    assert abort_code(rig, m.sdo_write, 1, (0x1A03, 0, 1, False),
                      3) == co.ABORT_MAPPING_LENGTH
    # Read-only and transmit-only objects do not go into an RPDO; entries need a cleared count.
    m.sdo_write(1, (0x1401, 1, 4, False), 0x301 | co.COB_ID_INVALID)
    m.sdo_write(1, (0x1601, 0, 1, False), 0)
    for entry in (0x10000020, 0x60410010, 0x60640020):
        assert abort_code(rig, m.sdo_write, 1, (0x1601, 1, 4, False),
                          entry) == co.ABORT_NOT_MAPPABLE
    assert abort_code(rig, m.sdo_write, 1, (0x1601, 1, 4, False),
                      0x607A0010) == co.ABORT_NOT_MAPPABLE      # wrong length
    # A mapping cannot change while its PDO exists.
    assert abort_code(rig, m.sdo_write, 1, (0x1600, 0, 1, False), 0) == co.ABORT_STATE


def test_an_event_driven_rpdo_acts_on_reception(rig):
    # RPDO2 of drive 1, type 255, carries the controlword: the drive switches without a SYNC.
    m, drive = rig.master, rig.emulation.drives[1]
    m.sdo_write(1, (0x1401, 1, 4, False), 0x301 | co.COB_ID_INVALID)
    m.sdo_write(1, (0x1601, 0, 1, False), 0)
    m.sdo_write(1, (0x1601, 1, 4, False), 0x60400010)
    m.sdo_write(1, (0x1601, 0, 1, False), 1)
    m.sdo_write(1, (0x1401, 2, 1, False), 255)
    m.sdo_write(1, (0x1401, 1, 4, False), 0x301)
    assert drive.power == PS.SWITCH_ON_DISABLED
    m.bus.send(can.Message(arbitration_id=0x301, data=b'\x06\x00', is_extended_id=False))
    deadline = time.monotonic() + 1.0
    while drive.power != PS.READY_TO_SWITCH_ON and time.monotonic() < deadline:
        time.sleep(0.002)                         # no SYNC is sent meanwhile
    assert drive.power == PS.READY_TO_SWITCH_ON


def test_nmt_reset_communication_restores_power_on_communication_values(rig):
    m, drive = rig.master, rig.emulation.drives[2]
    assert m.sdo_read(2, co.PRODUCER_HEARTBEAT_TIME) == 50      # configured by the master
    assert m.sdo_read(2, (0x1800, 2, 1, False)) == 1
    assert m.sdo_read(2, co.CONSUMER_HEARTBEAT_TIME) != 0
    m.sdo_write(2, p402.HOME_OFFSET, 1234)                       # profile area: kept
    m.bus.send(can.Message(arbitration_id=0, data=bytes((co.NMT_RESET_COMMUNICATION, 2)),
                           is_extended_id=False))
    time.sleep(0.1)
    entries = drive_dictionary(2).entries
    for key in ((0x1017, 0), (0x1400, 2), (0x1800, 2), (0x1800, 1), (0x1A00, 0), (0x1016, 1),
                (0x1006, 0)):
        entry = entries[key]
        assert m.sdo_read(2, key + (entry.size, entry.signed)) == entry.default, key
    assert m.sdo_read(2, p402.HOME_OFFSET) == 1234
    assert drive.nmt_state == co.PRE_OPERATIONAL


def test_nmt_reset_node_powers_the_stage_off_and_forgets_the_mode(rig):
    assert rig.finish(rig.drive.enable())[0]
    drive = rig.emulation.drives[4]
    assert drive.power == PS.OPERATION_ENABLED
    rig.master.bus.send(can.Message(arbitration_id=0, data=bytes((co.NMT_RESET_NODE, 4)),
                                    is_extended_id=False))
    time.sleep(0.1)
    assert drive.power == PS.SWITCH_ON_DISABLED
    assert rig.master.sdo_read(4, p402.MODES_DISPLAY) == 0
    assert rig.master.sdo_read(4, p402.QUICK_STOP_OPTION) == p402.QUICK_STOP_RAMP_TO_DISABLED


def test_the_master_configures_the_safety_net_on_every_drive(rig):
    m = rig.master
    for nid in m.node_ids:
        assert m.sdo_read(nid, co.CONSUMER_HEARTBEAT_TIME) == 127 << 16 | 250
        assert m.sdo_read(nid, p402.ABORT_CONNECTION_OPTION) == 3
        assert m.sdo_read(nid, p402.QUICK_STOP_OPTION) == 6
        assert m.sdo_read(nid, co.COMMUNICATION_CYCLE_PERIOD) == 4000      # 250 Hz [us]
    assert m.counters['heartbeats_sent'] >= 1


def _start_up_refused(geometry, match, **rig_args):
    rig = Rig(geometry, **rig_args)
    try:
        with pytest.raises(CanStartupError, match=match):
            rig.master.start_up()
    finally:
        rig.close()


def test_a_drive_with_two_rpdos_and_two_tpdos_is_mapped_and_one_with_one_tpdo_refused(geometry):
    rig = Rig(geometry, drive_args={'rpdos': 2, 'tpdos': 2}).start()
    try:
        assert rig.master.pdo_records[1] == (2, 2)
        assert rig.finish(rig.drive.enable())[0]
    finally:
        rig.close()
    _start_up_refused(geometry, r'drive 1 has 2 RPDO and 1 TPDO records .* needs 1 and 2',
                      drive_args={'rpdos': 2, 'tpdos': 1})


def test_a_drive_of_another_vendor_or_product_is_refused_by_name(geometry):
    _start_up_refused(geometry, r'node 1 reports vendor id 0x00000000 .*, configured 0x0000009A',
                      vendor_id=0x0000009A)
    _start_up_refused(geometry, r'node 1 reports product code 0x00D5BEA3 .*, configured '
                      r'0x00000001', product_code=1)
    rig = Rig(geometry, product_code=EMULATED_PRODUCT_CODE)
    try:
        rig.master.start_up()                     # the right product: accepted
    finally:
        rig.close()


@pytest.mark.parametrize('option, final', [(2, PS.SWITCH_ON_DISABLED),
                                           (6, PS.QUICK_STOP_ACTIVE)])
def test_a_quick_stop_ends_as_its_option_code_says(rig, geometry, option, final):
    assert rig.finish(rig.drive.enable())[0]
    for nid in rig.master.node_ids:
        rig.master.sdo_write(nid, p402.QUICK_STOP_OPTION, option)
    rig.emulation.inject_fault(2)                 # the driver's safe stop: quick stop the rest
    rig.run(0.3)
    assert [s for i, s in enumerate(rig.master.power_states()) if i != 1] == [final] * 5


def _stream_then_lose_the_master(rig, geometry, velocity):
    """Move, then stop the cycle (heartbeat, SYNC, RPDOs) as a killed master would."""
    assert rig.finish(rig.drive.enable())[0]
    goal = rack_lengths_exact(geometry, [0.25, 0, 0, 0, 0])
    targets = ramp(rig.q_start, goal, 400)
    it = iter(zip(targets, np.gradient(targets, 1 / 250.0, axis=0), strict=True))

    def each():
        q, v = next(it)
        rig.drive.command(rig.drive.now, RACK_NAMES, q, v if velocity else ())
    # Mid-way, at speed: stepped SYNC by SYNC, so that a loaded machine's late emulation
    # thread cannot leave the drives behind the ramp (they were found barely moving then).
    rig.run(0.8, each, lockstep=True)
    drives = rig.emulation.drives.values()
    lost_at = time.monotonic()
    moving = np.array([d.velocity for d in drives])
    start = np.array([d.position for d in drives])
    while not all(d.power == PS.QUICK_STOP_ACTIVE and d.velocity == 0 for d in drives):
        assert time.monotonic() - lost_at < 2.0, [d.power for d in drives]
        time.sleep(0.002)
    return lost_at, moving, start, np.array([d.position for d in drives])


@pytest.mark.parametrize('mode', [p402.MODE_CSP, p402.MODE_CSV])
def test_a_lost_master_quick_stops_every_drive_within_its_consumer_time(geometry, mode):
    events = []
    rig = Rig(geometry, mode=mode, drive_args={'on_event': lambda d, name, now, detail: events
                                               .append((name, d.node_id, now))})
    rig.start()
    try:
        lost_at, moving, start, stopped = _stream_then_lose_the_master(
            rig, geometry, mode == p402.MODE_CSV)
        consumer = rig.config.master_heartbeat_timeout
        detected = {nid: now for name, nid, now in events if name == 'master lost'}
        assert sorted(detected) == list(rig.master.node_ids)
        # Within the consumer time of the last heartbeat (sent at most a period before).
        assert max(detected.values()) - lost_at <= consumer + 0.05
        # The travel after the last command: at most the speed over the consumer time, plus
        # the quick-stop ramp's braking distance.
        decel = rig.config.quick_stop_deceleration
        bound = np.abs(moving) * (consumer + 0.05) + moving ** 2 / (2 * decel) + 2
        assert np.all(np.abs(stopped - start) <= bound), (stopped - start, bound)
        assert np.any(np.abs(moving) > 0.2 * rig.config.max_velocity)   # it was moving
        # A new master (here: the same, started again) brings them back without a jump.
        rig.master.start_up()
        rig.drive = type(rig.drive)(rig.master, rig.geometry, rig.scaling, rig.limits, 0.2)
        rig.run(0.1)
        assert rig.drive.state.state == DriveState.DISABLED
        assert rig.finish(rig.drive.enable())[0]
        rig.run(0.3)
        np.testing.assert_allclose(rig.master.position, stopped, atol=2)
    finally:
        rig.close()


def test_the_emulated_drive_dictionary_refuses_impossible_pdo_counts():
    with pytest.raises(ValueError, match='1 to 4 RPDOs and TPDOs'):
        drive_dictionary(1, rpdos=0)


def test_a_datagram_that_is_no_frame_on_the_udp_bus_is_counted_and_ignored(geometry):
    # udp_multicast carries msgpack-packed frames; anything else on its port is not a frame.
    import socket

    from dsbeam_control.can.drives import DEFAULT_GROUP
    port = 39000 + os.getpid() % 1000
    rig = Rig(geometry, udp_port=port).start()
    try:
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        for _ in range(5):
            sender.sendto(b'not a frame', (DEFAULT_GROUP, port))
        sender.close()
        rig.run(0.2)
        assert rig.master.counters['receive_errors'] >= 5
        assert rig.master.bus_error is None and rig.drive.state.state == DriveState.DISABLED
        assert rig.finish(rig.drive.enable())[0]
    finally:
        rig.close()


def test_emulated_drives_frozen_with_their_process_do_not_see_the_master_lost(geometry):
    # In-process emulation on a loaded host: when the drives' serving thread is not scheduled
    # for longer than the consumer time, the master's heartbeats still came (they wait on the
    # bus); a device frozen with its process sees no time pass and does not trip.
    import threading
    events = []
    rig = Rig(geometry, drive_args={'on_event': lambda d, name, now, detail: events.append(
        name)}).start()
    try:
        assert rig.finish(rig.drive.enable())[0]
        frozen = threading.Thread(target=rig.emulation.stall, args=(0.4,))
        frozen.start()
        rig.run(0.6)
        frozen.join()
        rig.run(0.2)
        assert 'master lost' not in events
        # Still operational (a heartbeat event would have sent them pre-operational); the
        # master, not frozen, saw them silent and stopped them, as it must.
        assert all(d.nmt_state == co.OPERATIONAL for d in rig.emulation.drives.values())
    finally:
        rig.close()
