"""CANopen codec, CiA 402 state machine, PDO mapping, units and the bus budget (no bus)."""

import math

import numpy as np
import pytest
from dsbeam_control.can import cia402 as p402
from dsbeam_control.can import protocol as co
from dsbeam_control.can.bus_budget import cycle_budget, frame_bits
from dsbeam_control.can.pdo import (
    CYCLIC_TPDO_BYTES,
    RPDO_BYTES,
    RPDOS,
    TPDOS,
    mapping_entry,
    pdo_struct,
    unpack_mapping_entry,
)
from dsbeam_control.can.settings import default_limits, driver_budget
from dsbeam_control.can.units import RackScaling
from dsbeam_control.kinematics import rack_lengths_exact
from kin_helpers import random_configurations

PS = p402.PowerState


# ------------------------------------------------------------------------------ bus budget
def _stuff_bits(bits):
    """Count the stuff bits a transmitter inserts into ``bits`` (independent of the formula)."""
    count, run, last = 0, 0, None
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == 5:
            count += 1
            last, run = 1 - bit, 1     # the stuff bit starts a new run of the opposite level
    return count


@pytest.mark.parametrize('data_bytes', range(9))
def test_frame_bits_nominal_and_worst_case_stuffing(data_bytes):
    nominal = 47 + 8 * data_bytes
    assert frame_bits(data_bytes, worst_case=False) == nominal
    # The worst pattern: five equal bits, then runs of four that each stuffed bit completes.
    length = 34 + 8 * data_bytes
    pattern = [0] * 5
    level = 1
    while len(pattern) < length:
        pattern += [level] * 4
        level = 1 - level
    worst = _stuff_bits(pattern[:length])
    assert frame_bits(data_bytes) == nominal + worst
    rng = np.random.default_rng(data_bytes)
    for _ in range(200):          # no other pattern stuffs more
        assert _stuff_bits(rng.integers(0, 2, length).tolist()) <= worst


def test_frame_bits_match_the_shared_notes():
    # ros2-jazzy-from-pypi.md: an 8-byte frame is 111 bits nominal, up to 135 with stuffing.
    assert (frame_bits(8, worst_case=False), frame_bits(8)) == (111, 135)


@pytest.mark.parametrize('bad', [-1, 9, 2.5, True])
def test_frame_bits_refuses_impossible_frames(bad):
    with pytest.raises(ValueError, match='0..8 data bytes'):
        frame_bits(bad)


def test_cycle_budget_of_the_driver_mapping():
    budget = driver_budget(1_000_000, 0.05)
    # SYNC + 6 RPDOs of 6 bytes + 6 cyclic TPDOs of 8 bytes.
    assert RPDO_BYTES == (6,) and CYCLIC_TPDO_BYTES == (8,)
    assert budget.frames_per_cycle == 13
    assert budget.bits_per_cycle == frame_bits(0) + 6 * frame_bits(6) + 6 * frame_bits(8)
    # Heartbeats (1 byte each 50 ms) and the 100 ms statusword (2 bytes) per drive.
    assert budget.background_bits_per_second == pytest.approx(
        6 * (frame_bits(1) / 0.05 + frame_bits(2) / 0.1))
    assert budget.load(250.0) < 0.5 < budget.load(350.0)
    assert budget.load(budget.max_rate(0.5)) == pytest.approx(0.5)
    budget.check_rate(250.0, 0.5)
    with pytest.raises(ValueError, match=r'control rate 400 Hz needs .* allows at most 3\d\d'):
        budget.check_rate(400.0, 0.5)


def test_statusword_in_the_cyclic_tpdo_would_break_the_ceiling_at_250_hz():
    # pdo.py's reason for sending the statusword on change: as a second cyclic TPDO (statusword
    # + position, 6 bytes; velocity, 4 bytes) the default 250 Hz needs 51 % of 1 Mbit/s.
    alternative = cycle_budget([6], [6, 4], 6, 1_000_000, 0.05)
    assert alternative.load(250.0) == pytest.approx(0.509, abs=5e-4)
    assert driver_budget(1_000_000, 0.05).load(250.0) < 0.5


def test_budget_scales_with_bitrate():
    fast, slow = cycle_budget([6], [8], 6, 1e6), cycle_budget([6], [8], 6, 5e5)
    assert slow.load(100) == pytest.approx(2 * fast.load(100))
    with pytest.raises(ValueError, match='bitrate'):
        cycle_budget([6], [8], 6, 0)


# -------------------------------------------------------------------------------- codec
@pytest.mark.parametrize('size,value,signed', [(1, 200, False), (2, 0xBEEF, False),
                                               (4, -123456, True), (4, 2 ** 31 - 1, True)])
def test_sdo_download_round_trip(size, value, signed):
    data = co.sdo_download(0x607A, 0, value, size, signed)
    kind, index, sub, raw, sized = co.decode_sdo_request(data)
    assert (kind, index, sub, len(data), sized, len(raw)) == ('download', 0x607A, 0, 8, True,
                                                               size)
    assert int.from_bytes(raw, 'little', signed=signed) == value


def test_expedited_transfers_without_a_size_indication_are_decoded():
    # CiA 301 allows e = 1, s = 0 (expedited, size not indicated) both ways: the four data
    # bytes are then the object's value (its size of them).
    request = bytes((0x22, 0x40, 0x60, 0x00, 0x0F, 0x00, 0x00, 0x00))
    assert co.decode_sdo_request(request) == ('download', 0x6040, 0, b'\x0f\x00\x00\x00',
                                              False)
    reply = bytes((0x42, 0x41, 0x60, 0x00, 0x37, 0x02, 0x00, 0x00))
    assert co.decode_sdo_response(reply) == ('upload', 0x6041, 0, b'\x37\x02\x00\x00')
    # A client's abort is decoded (the server must not answer it).
    assert co.decode_sdo_request(co.sdo_abort(0x6041, 0, 0x05040000)) == (
        'abort', 0x6041, 0, 0x05040000, True)
    with pytest.raises(co.FrameError, match='segmented'):
        co.decode_sdo_response(bytes((0x41, 0x08, 0x10, 0x00, 0x20, 0, 0, 0)))


def test_sdo_upload_and_abort_round_trip():
    assert co.decode_sdo_request(co.sdo_upload_request(0x1000, 0))[:3] == ('upload', 0x1000, 0)
    reply = co.decode_sdo_response(co.sdo_upload_response(0x6041, 0, b'\x37\x02'))
    assert reply == ('upload', 0x6041, 0, b'\x37\x02')
    assert co.decode_sdo_response(co.sdo_download_response(0x6060, 0)) == (
        'download', 0x6060, 0, None)
    abort = co.decode_sdo_response(co.sdo_abort(0x1234, 5, co.ABORT_NO_OBJECT))
    assert abort == ('abort', 0x1234, 5, co.ABORT_NO_OBJECT)
    assert 'object does not exist' in str(co.SdoAbortError(3, 0x1234, 5, co.ABORT_NO_OBJECT))


@pytest.mark.parametrize('decoder,data,match', [
    (co.decode_sdo_response, b'\x60\x00', '2 bytes'),
    (co.decode_sdo_response, b'\x21' + bytes(7), 'not an expedited'),
    (co.decode_sdo_request, b'\x21' + bytes(7), 'expedited only'),
    (co.decode_emcy, b'\x10\x23', '2 bytes'),
    (co.decode_heartbeat, b'\x05\x00', '2 bytes'),
    (co.decode_heartbeat, b'\x33', 'unknown NMT state'),
])
def test_malformed_frames_raise_frame_error(decoder, data, match):
    with pytest.raises(co.FrameError, match=match):
        decoder(data)


def test_emcy_and_heartbeat():
    assert co.decode_emcy(co.emcy(0x2310, 0x03, b'abc')) == (0x2310, 0x03)
    assert co.decode_heartbeat(bytes((co.OPERATIONAL,))) == co.OPERATIONAL
    assert co.emcy_name(0x4210) == 'excess temperature (device)'
    assert co.emcy_name(0x3333) == 'voltage error'   # by class when not listed


@pytest.mark.parametrize('bad', [0, 128, -1, 1.0, True])
def test_node_ids_are_checked(bad):
    with pytest.raises(ValueError, match='1..127'):
        co.check_node_id(bad)


# ---------------------------------------------------------------------------- CiA 402
@pytest.mark.parametrize('state', list(PS))
def test_statusword_encodes_and_decodes_every_state(state):
    for extra in (0, p402.SW_TARGET_REACHED | p402.SW_OP_SPECIFIC_12):
        assert p402.decode_statusword(p402.statusword(state, extra)) == state


def test_statusword_examples_from_cia402():
    # Typical drive values: 0x0250 switch on disabled, 0x0231 ready, 0x0233 switched on,
    # 0x0237 operation enabled, 0x0217 quick stop active, 0x0218 fault.
    for word, state in ((0x0250, PS.SWITCH_ON_DISABLED), (0x0231, PS.READY_TO_SWITCH_ON),
                        (0x0233, PS.SWITCHED_ON), (0x0237, PS.OPERATION_ENABLED),
                        (0x0217, PS.QUICK_STOP_ACTIVE), (0x0218, PS.FAULT),
                        (0x021F, PS.FAULT_REACTION_ACTIVE), (0x0000, PS.NOT_READY_TO_SWITCH_ON)):
        assert p402.decode_statusword(word) == state


@pytest.mark.parametrize('state,word,after', [
    (PS.SWITCH_ON_DISABLED, p402.CW_SHUTDOWN, PS.READY_TO_SWITCH_ON),          # 2
    (PS.READY_TO_SWITCH_ON, p402.CW_SWITCH_ON, PS.SWITCHED_ON),                # 3
    (PS.SWITCHED_ON, p402.CW_ENABLE_OPERATION, PS.OPERATION_ENABLED),          # 4
    (PS.OPERATION_ENABLED, p402.CW_SWITCH_ON, PS.SWITCHED_ON),                 # 5
    (PS.SWITCHED_ON, p402.CW_SHUTDOWN, PS.READY_TO_SWITCH_ON),                 # 6
    (PS.READY_TO_SWITCH_ON, p402.CW_DISABLE_VOLTAGE, PS.SWITCH_ON_DISABLED),   # 7
    (PS.OPERATION_ENABLED, p402.CW_SHUTDOWN, PS.READY_TO_SWITCH_ON),           # 8
    (PS.OPERATION_ENABLED, p402.CW_DISABLE_VOLTAGE, PS.SWITCH_ON_DISABLED),    # 9
    (PS.SWITCHED_ON, p402.CW_QUICK_STOP, PS.SWITCH_ON_DISABLED),               # 10
    (PS.OPERATION_ENABLED, p402.CW_QUICK_STOP, PS.QUICK_STOP_ACTIVE),          # 11
    (PS.QUICK_STOP_ACTIVE, p402.CW_DISABLE_VOLTAGE, PS.SWITCH_ON_DISABLED),    # 12
    (PS.QUICK_STOP_ACTIVE, p402.CW_ENABLE_OPERATION, PS.OPERATION_ENABLED),    # 16
    (PS.SWITCH_ON_DISABLED, p402.CW_ENABLE_OPERATION, PS.SWITCH_ON_DISABLED),  # no shortcut
    (PS.FAULT, p402.CW_ENABLE_OPERATION, PS.FAULT),
])
def test_controlword_transitions(state, word, after):
    assert p402.apply_controlword(state, word, 0) == after


def test_fault_reset_needs_a_rising_edge():
    assert p402.apply_controlword(PS.FAULT, p402.CW_FAULT_RESET, p402.CW_FAULT_RESET) == PS.FAULT
    assert p402.apply_controlword(PS.FAULT, p402.CW_FAULT_RESET, 0) == PS.SWITCH_ON_DISABLED


def test_master_controlwords_walk_a_drive_to_operation_enabled_and_back():
    state, previous, path = PS.SWITCH_ON_DISABLED, 0, []
    for _ in range(5):
        word = p402.controlword_towards(state, True)
        state, previous = p402.apply_controlword(state, word, previous), word
        path.append(state)
    assert path[:3] == [PS.READY_TO_SWITCH_ON, PS.SWITCHED_ON, PS.OPERATION_ENABLED]
    assert path[3:] == [PS.OPERATION_ENABLED] * 2
    word = p402.controlword_towards(state, False)
    assert p402.apply_controlword(state, word, previous) == PS.SWITCH_ON_DISABLED


# ------------------------------------------------------------------------------- PDOs
def test_pdo_mapping_entries_and_layouts():
    assert mapping_entry(p402.TARGET_POSITION) == 0x607A0020
    assert unpack_mapping_entry(0x60400010) == (0x6040, 0, 2)
    assert pdo_struct(RPDOS[0]).size == 6
    assert pdo_struct(TPDOS[0]).size == 8 and pdo_struct(TPDOS[1]).size == 2
    layout = pdo_struct(RPDOS[0])
    assert layout.unpack(layout.pack(0x000F, -5)) == (0x000F, -5)


# ------------------------------------------------------------------------------ units
def test_units_round_trip_within_half_a_count(geometry, rng):
    scaling = RackScaling(geometry.pinion_radius, 3.5, geometry.encoder_counts,
                          [1, -1, 1, -1, 1, 1], [0, 100, -2000, 5, 0, 77])
    assert scaling.counts_per_metre == pytest.approx(
        geometry.encoder_counts * 3.5 / (2 * math.pi * geometry.pinion_radius))
    for x in random_configurations(geometry, rng, 200):
        q = rack_lengths_exact(geometry, x)
        back = scaling.to_metres(scaling.to_counts(q))
        assert np.max(np.abs(back - q)) <= 0.5 * scaling.metres_per_count + 1e-15
    counts = rng.integers(-10 ** 6, 10 ** 6, 6)
    np.testing.assert_array_equal(scaling.to_counts(scaling.to_metres(counts)), counts)
    v = rng.normal(0, 0.05, 6)
    np.testing.assert_allclose(scaling.velocity_to_metres(scaling.velocity_to_counts(v)), v)


def test_units_sign_and_offset(geometry):
    scaling = RackScaling(0.005, 1.0, 4096, [1, -1, 1, 1, 1, 1], [0, 0, 1000, 0, 0, 0])
    counts = scaling.to_counts(np.full(6, 2 * math.pi * 0.005))   # one pinion turn
    np.testing.assert_array_equal(counts, [4096, -4096, 5096, 4096, 4096, 4096])


@pytest.mark.parametrize('kwargs,match', [
    ({'pinion_radius': 0.0}, 'pinion_radius'), ({'gear_ratio': -1.0}, 'gear_ratio'),
    ({'encoder_resolution': float('nan')}, 'encoder_resolution'),
    ({'sign': [1, 1, 1, 1, 1, 0]}, 'rack_sign'), ({'sign': [1] * 5}, 'rack_sign'),
    ({'offset': [0.5] * 6}, 'rack_offset'),
])
def test_units_refuse_bad_parameters(kwargs, match):
    args = {'pinion_radius': 0.005, 'gear_ratio': 1.0, 'encoder_resolution': 4096,
            'sign': [1] * 6, 'offset': [0] * 6}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        RackScaling(**args)


def test_units_refuse_positions_beyond_32_bit(geometry):
    scaling = RackScaling(1e-4, 1000.0, 2 ** 24, [1] * 6, [0] * 6)
    with pytest.raises(ValueError, match='32-bit'):
        scaling.to_counts(np.full(6, 0.3))
    with pytest.raises(ValueError, match='32-bit'):
        scaling.to_counts([np.nan] * 6)


def test_default_software_limits_contain_every_reachable_rack_length(geometry, rng):
    limits = default_limits(geometry)
    for bend in (0.5, 1.0):
        for x in random_configurations(geometry, rng, 2000, bend=bend):
            q = rack_lengths_exact(geometry, x)
            assert np.all(q >= limits[:, 0]) and np.all(q <= limits[:, 1])


def test_the_named_objects_and_codes_are_the_standards():
    """The one source of CANopen numbers (protocol.py, cia402.py) against CiA 301 and 402."""
    assert co.DEVICE_TYPE == (0x1000, 0, 4, False)
    assert co.ERROR_REGISTER == (0x1001, 0, 1, False)
    assert co.PRODUCER_HEARTBEAT_TIME == (0x1017, 0, 2, False)
    assert (co.RPDO_COMMUNICATION, co.RPDO_MAPPING, co.TPDO_COMMUNICATION, co.TPDO_MAPPING,
            co.PDO_PARAMETERS_END) == (0x1400, 0x1600, 0x1800, 0x1A00, 0x1C00)
    assert (co.PDO_COB_ID, co.PDO_TRANSMISSION_TYPE, co.PDO_EVENT_TIMER) == (1, 2, 5)
    assert co.TPDO_BASE == (0x180, 0x280, 0x380, 0x480)
    assert co.RPDO_BASE == (0x200, 0x300, 0x400, 0x500)
    assert (co.EMCY_BASE, co.SDO_TX_BASE, co.SDO_RX_BASE, co.HEARTBEAT_BASE) == (
        0x080, 0x580, 0x600, 0x700)
    assert p402.ERROR_CODE == (0x603F, 0, 2, False)
    assert (co.EMCY_ERROR_RESET, co.EMCY_OVER_CURRENT, co.EMCY_PDO_LENGTH) == (
        0x0000, 0x2310, 0x8210)
    assert co.CAN_ERR_BUSOFF == 0x40      # linux/can/error.h
    for base in (*co.TPDO_BASE, *co.RPDO_BASE, co.EMCY_BASE, co.SDO_TX_BASE, co.HEARTBEAT_BASE):
        assert base & co.COB_FUNCTION_MASK == base and (base + 127) & co.COB_NODE_MASK == 127
