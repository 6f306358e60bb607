"""The CAN master and drive policy against emulated CiA 402 drives on a python-can virtual bus.

Real python-can buses and frames, the same code the can_driver node runs; the cycle is stepped
by the test at 250 Hz.
"""

import numpy as np
import pytest
from can_helpers import Rig, ramp
from dsbeam_control.can import cia402 as p402
from dsbeam_control.can.master import CanStartupError
from dsbeam_control.drive.commands import CommandError
from dsbeam_control.drive.state import DriveState
from dsbeam_control.kinematics import RACK_NAMES, rack_lengths_exact

PS = p402.PowerState


def enabled(rig):
    assert rig.finish(rig.drive.enable()) == (True, 0, 'enabled')
    return rig


def stream(rig, targets):
    it = iter(targets)

    def each():
        q = next(it, None)
        if q is not None:
            rig.drive.command(rig.drive.now, RACK_NAMES, q)
    rig.run(len(targets) / 250.0 + 0.1, each)


def test_start_up_configures_every_drive(rig):
    m = rig.master
    for i, nid in enumerate(m.node_ids):
        assert m.sdo_read(nid, p402.MODES_DISPLAY) == p402.MODE_CSP
        assert m.sdo_read(nid, (0x1017, 0, 2, False)) == 50              # heartbeat [ms]
        assert m.sdo_read(nid, (0x1A00, 1, 4, False)) == 0x60640020       # position actual
        assert m.sdo_read(nid, (0x1800, 2, 1, False)) == 1                # every SYNC
        assert m.sdo_read(nid, p402.INTERPOLATION_PERIOD) == 40           # 40 x 1e-4 s
        assert (m.sdo_read(nid, p402.SOFT_LIMIT_MIN),
                m.sdo_read(nid, p402.SOFT_LIMIT_MAX)) == rig.config.soft_limits[i]
    # Feedback already arrives and reads the emulated encoders in metres.
    np.testing.assert_allclose(rig.positions(), rig.q_start, atol=rig.scaling.metres_per_count)
    assert rig.drive.state.state == DriveState.DISABLED


def test_enable_walks_the_cia402_state_machine(rig):
    seen = []
    op = rig.drive.enable()
    while not op.done:
        rig.run(0.004)
        seen.append(rig.master.power_states()[0])
    assert op.result[0] and rig.drive.state.state == DriveState.HOLDING
    order = [s for i, s in enumerate(seen) if i == 0 or seen[i - 1] != s]
    assert order[-3:] == [PS.READY_TO_SWITCH_ON, PS.SWITCHED_ON, PS.OPERATION_ENABLED]
    assert rig.finish(rig.drive.enable())[2] == 'already enabled'
    assert rig.finish(rig.drive.disable())[0]
    assert all(ps == PS.SWITCH_ON_DISABLED for ps in rig.master.power_states())


def test_csp_streaming_follows_the_commands(rig, geometry):
    enabled(rig)
    goal = rack_lengths_exact(geometry, [0.22, 2.0, -1.0, 3.0, 1.0])
    targets = ramp(rig.q_start, goal, 250)       # one second at 250 Hz
    errors = []

    def each_with_error():
        errors.append(np.max(np.abs(rig.positions() - rig.scaling.to_metres(
            rig.drive.commanded))))
    it = iter(targets)

    def each():
        rig.drive.command(rig.drive.now, RACK_NAMES, next(it, goal))   # then hold the goal
        each_with_error()
    rig.run(1.3, each, lockstep=True)
    assert rig.drive.state.state == DriveState.ENABLED, rig.drive.state.message
    # Feedback lags the command by the SYNC round trip and the drive's 2 ms lag only.
    peak_step = np.max(np.abs(np.diff(targets, axis=0)))
    assert max(errors[5:]) < 4 * peak_step + 2 * rig.scaling.metres_per_count
    np.testing.assert_allclose(rig.positions(), goal, atol=rig.scaling.metres_per_count)
    assert rig.master.counters['cycles'] >= 300


def test_profile_position_fallback_reaches_the_target(geometry):
    rig = Rig(geometry, mode=p402.MODE_PP).start()
    try:
        enabled(rig)
        goal = rack_lengths_exact(geometry, [0.21, 1.0, 0.0, 0.0, 0.0])
        stream(rig, ramp(rig.q_start, goal, 200))
        rig.run(0.5)
        assert rig.master.sdo_read(1, p402.MODES_DISPLAY) == p402.MODE_PP
        np.testing.assert_allclose(rig.positions(), goal, atol=rig.scaling.metres_per_count)
    finally:
        rig.close()


def test_cyclic_synchronous_velocity_follows_the_commands(geometry):
    # CSV (mode 9), added through the mode registry: RPDO1 carries the target velocity, the
    # master closes the position loop with the commanded velocity as feed-forward.
    from dsbeam_control.can.modes import CSV_GAIN_PER_RATE
    # Stepped by SYNCs (lockstep, no run-on): the lag is counted in cycles, not in how late
    # this thread was scheduled (a late SYNC lets a real CSV motor run on at its velocity).
    rig = Rig(geometry, mode=p402.MODE_CSV, drive_args={'run_on': False}).start()
    try:
        m = rig.master
        for nid in m.node_ids:
            assert m.sdo_read(nid, p402.MODES_DISPLAY) == p402.MODE_CSV
            assert m.sdo_read(nid, (0x1600, 2, 4, False)) == 0x60FF0020    # target velocity
        enabled(rig)
        before = rig.positions()
        rig.run(0.3)                    # enabled and held: no drift, no jump
        np.testing.assert_allclose(rig.positions(), before, atol=rig.scaling.metres_per_count)
        goal = rack_lengths_exact(geometry, [0.22, 2.0, -1.0, 3.0, 1.0])
        targets = ramp(rig.q_start, goal, 250)
        velocity = np.gradient(targets, 1 / 250.0, axis=0)
        lag = []
        it = iter(zip(targets, velocity, strict=True))

        def each():
            q, v = next(it, (goal, np.zeros(6)))
            rig.drive.command(rig.drive.now, RACK_NAMES, q, v)
            lag.append(np.max(np.abs(rig.positions() - rig.scaling.to_metres(
                rig.drive.commanded))))
        rig.run(1.6, each, lockstep=True)
        assert rig.drive.state.state == DriveState.ENABLED, rig.drive.state.message
        # With feed-forward the lag is a few cycles of motion, not the P loop's v / gain.
        peak_speed = np.max(np.abs(velocity))
        assert max(lag[10:250]) < 0.5 * peak_speed / (CSV_GAIN_PER_RATE * 250.0)
        np.testing.assert_allclose(rig.positions(), goal, atol=2 * rig.scaling.metres_per_count)
        # A disabled drive gets no velocity: the racks stay where they are.
        assert rig.finish(rig.drive.disable())[0]
        held = rig.positions()
        rig.run(0.2)
        np.testing.assert_allclose(rig.positions(), held, atol=rig.scaling.metres_per_count)
    finally:
        rig.close()


def test_the_mode_registry_is_the_one_source_of_modes():
    from dsbeam_control.can import modes
    from dsbeam_control.can.master import MasterConfig
    from dsbeam_control.can.settings import CAN_PARAMETERS
    assert modes.commandable_names() == ('csp', 'pp', 'csv')
    assert {m.code for m in modes.MODES.values()} == {8, 1, 9, 6}
    mode_row = next(row for row in CAN_PARAMETERS if row.name == 'mode')
    assert mode_row.choices == modes.commandable_names()
    with pytest.raises(ValueError, match='registered twice'):
        modes.register(modes.CyclicSynchronousVelocity)
    for code in (p402.MODE_HOMING, 3, 0):      # homing is not streamed; 3 is not registered
        with pytest.raises(ValueError, match='csv'):
            MasterConfig((1, 2, 3, 4, 5, 6), 250.0, mode=code)


def test_drive_fault_with_emcy_stops_all_racks_and_recover_brings_them_back(rig, geometry):
    enabled(rig)
    goal = rack_lengths_exact(geometry, [0.23, 0.0, 0.0, 0.0, 0.0])
    targets = ramp(rig.q_start, goal, 250)
    it = iter(targets)
    injected = []

    def each():
        q = next(it, None)
        if q is not None:
            rig.drive.command(rig.drive.now, RACK_NAMES, q)
        if len(injected) == 0 and rig.drive.cycles > 120:
            rig.emulation.inject_fault(3, 0x2310)
            injected.append(rig.positions().copy())
    # SYNC by SYNC: the feedback read at the fault is that SYNC's, and the stop is counted in
    # SYNCs, not in how late this thread ran on a loaded machine.
    rig.run(0.8, each, lockstep=True)
    d = rig.drive
    assert d.state.state == DriveState.FAULT
    assert 'drive 3 fault: EMCY 0x2310 (continuous over-current)' in d.state.message
    assert rig.master.error_code[2] == 0x2310
    states = rig.master.power_states()
    assert states[2] == PS.FAULT and all(s == PS.QUICK_STOP_ACTIVE for i, s in enumerate(states)
                                         if i != 2)
    # Safe stop: the racks stopped near where they were, far from the goal.
    held = rig.positions()
    assert np.max(np.abs(held - injected[0])) < 0.003
    assert np.max(np.abs(held - goal)) > 0.005
    # While in fault, commands are not accepted and the racks do not move.
    ok, code, _ = d.command(d.now, RACK_NAMES, goal)
    rig.run(0.2)
    assert not ok and code == -5
    np.testing.assert_allclose(rig.positions(), held, atol=2 * rig.scaling.metres_per_count)
    assert rig.finish(d.enable())[0] is False
    assert rig.finish(d.recover()) == (True, 0, 'fault cleared; drives disabled: call enable')
    assert rig.master.error_code[2] == 0
    assert all(s == PS.SWITCH_ON_DISABLED for s in rig.master.power_states())
    enabled(rig)
    stream(rig, ramp(held, goal, 250))          # within the rack speed limit (step guard)
    rig.run(0.3)
    np.testing.assert_allclose(rig.positions(), goal, atol=rig.scaling.metres_per_count)
    assert rig.master.counters['emcy'] == 2          # the fault and its reset


def test_heartbeat_loss_is_a_lost_drive(rig):
    enabled(rig)
    rig.emulation.set_heartbeat_lost(5)
    rig.run(0.3)
    d = rig.drive
    assert d.state.state == DriveState.FAULT
    assert 'drive 5 lost: no heartbeat' in d.state.message
    result = rig.finish(d.recover())
    assert result[0] is False and 'drive 5 lost' in result[2]
    rig.emulation.set_heartbeat_lost(5, False)
    rig.run(0.1)
    assert rig.finish(d.recover())[0]
    enabled(rig)


def test_a_silent_drive_trips_the_feedback_or_heartbeat_supervision(rig):
    enabled(rig)
    rig.emulation.set_silent(2)
    rig.run(0.3)
    assert rig.drive.state.state == DriveState.FAULT
    assert 'drive 2' in rig.drive.state.message
    rig.emulation.set_silent(2, False)
    rig.run(0.1)
    assert rig.finish(rig.drive.recover())[0]


def test_bus_off_stops_safely_and_recover_reopens_the_bus(rig):
    enabled(rig)
    old_bus = rig.master.bus
    rig.emulation.send_raw(0x40, bytes(8), is_error_frame=True)     # CAN_ERR_BUSOFF
    rig.run(0.05)
    assert rig.drive.state.state == DriveState.FAULT
    assert 'bus-off' in rig.drive.state.message
    assert rig.finish(rig.drive.recover())[0]
    assert rig.master.bus is not old_bus and rig.master.bus_error is None
    enabled(rig)


def test_a_failing_send_is_a_bus_fault_not_a_crash(rig):
    enabled(rig)
    rig.master.bus.shutdown()                 # every send now raises can.CanOperationError
    rig.run(0.05)
    assert rig.drive.state.state == DriveState.FAULT
    assert 'CAN bus fault' in rig.drive.state.message
    assert 'closed bus' in rig.drive.state.message
    assert rig.finish(rig.drive.recover())[0]
    enabled(rig)


def test_a_missing_drive_fails_start_up_with_its_id(geometry):
    rig = Rig(geometry, node_ids=(1, 2, 3, 4, 5, 7), drive_ids=(1, 2, 3, 4, 5, 6),
              boot_timeout=0.2)
    try:
        with pytest.raises(CanStartupError, match=r'drives \[7\] sent no boot-up'):
            rig.master.start_up()
    finally:
        rig.close()


def test_out_of_limit_and_invalid_commands_are_refused_and_change_nothing(rig, geometry):
    enabled(rig)
    before = rig.drive.commanded.copy()
    tight = rig.limits.copy()
    tight[3, 1] = rig.q_start[3] + 0.001
    rig.drive.limits = tight
    over = rig.q_start.copy()
    over[3] += 0.002
    with pytest.raises(CommandError, match='rack_c0 position .* outside its software limits'):
        rig.drive.command(rig.drive.now, RACK_NAMES, over)
    with pytest.raises(CommandError, match='finite'):
        rig.drive.command(rig.drive.now, RACK_NAMES, [np.nan] * 6)
    with pytest.raises(CommandError, match='outside'):
        rig.drive.command(rig.drive.now, RACK_NAMES, [0.6] * 6)
    rig.run(0.1)
    np.testing.assert_array_equal(rig.drive.commanded, before)
    np.testing.assert_allclose(rig.positions(), rig.q_start, atol=rig.scaling.metres_per_count)
    assert rig.drive.refused_commands == 3 and rig.drive.state.state == DriveState.HOLDING


def test_the_drive_clamps_targets_to_its_own_limits(geometry):
    # The drives' own 0x607D limits are the last line: a target past them (here forced past
    # the driver's checks) never moves the motor beyond, and the drive says so in bit 11.
    probe = Rig(geometry)
    start = int(probe.scaling.to_counts(probe.q_start)[0])
    limits = ((start - 1000, start + 200),) + probe.config.soft_limits[1:]
    probe.close()
    rig = Rig(geometry, soft_limits=limits).start()
    try:
        enabled(rig)
        rig.drive.state.accept_command(rig.drive.now)   # ENABLED without a command
        rig.drive.commanded[:] = rig.drive.target
        rig.drive.commanded[0] = start + 1000
        rig.run(0.15)
        assert rig.master.position[0] == start + 200
        assert rig.master.statusword[0] & p402.SW_INTERNAL_LIMIT
    finally:
        rig.close()


def test_malformed_and_unexpected_frames_are_counted_and_ignored(rig):
    enabled(rig)
    for cob, data in ((0x181, b'\x01\x02'), (0x281, bytes(7)), (0x701, b'\x33'),
                      (0x081, b'\x01'), (0x581, bytes(3))):
        rig.emulation.send_raw(cob, data, is_extended_id=False)
    rig.emulation.send_raw(0x123, b'x', is_extended_id=False)      # node 0x23: not ours
    rig.emulation.send_raw(0x1ABCDEF, b'\x00', is_extended_id=True)
    rig.emulation.send_raw(0x181, b'', is_remote_frame=True, is_extended_id=False)
    rig.run(0.1)
    counters = rig.master.counters
    assert counters['malformed'] == 5 and counters['unexpected'] == 3
    assert rig.drive.state.state == DriveState.HOLDING
    np.testing.assert_allclose(rig.positions(), rig.q_start, atol=rig.scaling.metres_per_count)


def test_a_flood_of_random_frames_changes_nothing(rig):
    # 3000 seeded frames: random identifiers of no drive of ours, and ours with a wrong length
    # (TPDOs, EMCY, SDO answers), standard and extended, some remote. Nothing may change, nothing
    # may raise; the drives keep holding where they were.
    from dsbeam_control.can.pdo import TPDO_BYTES
    enabled(rig)
    rng = np.random.default_rng(11)
    ours = set(rig.master.node_ids)
    expected = {0x180: TPDO_BYTES[0], 0x280: TPDO_BYTES[1], 0x080: 8, 0x580: 8}
    sent = 0
    while sent < 3000:
        kind = rng.integers(3)
        if kind == 0:                                   # an identifier of nobody here
            cob = int(rng.integers(0x800))
            if cob & 0x7F in ours or cob in (0x000, 0x080):
                continue
            rig.emulation.send_raw(cob, bytes(rng.integers(256, size=int(rng.integers(9)))),
                                   is_extended_id=False)
        elif kind == 1:                                 # ours, with a wrong length
            base = [0x180, 0x280, 0x080, 0x580][int(rng.integers(4))]
            length = int(rng.integers(9))
            if length == expected[base]:
                continue
            node = sorted(ours)[int(rng.integers(len(ours)))]
            rig.emulation.send_raw(base + node, bytes(rng.integers(256, size=length)),
                                   is_extended_id=False)
        else:                                           # extended identifiers
            rig.emulation.send_raw(int(rng.integers(0x800, 1 << 29)),
                                   bytes(rng.integers(256, size=int(rng.integers(9)))),
                                   is_extended_id=True)
        sent += 1
        if sent % 100 == 0:
            rig.run(0.01)
    rig.run(0.2)
    counters = rig.master.counters
    assert counters['malformed'] + counters['unexpected'] >= 2500, counters
    assert rig.drive.state.state == DriveState.HOLDING
    np.testing.assert_allclose(rig.positions(), rig.q_start, atol=rig.scaling.metres_per_count)


def test_watchdog_holds_when_commands_stop(rig, geometry):
    enabled(rig)
    goal = rack_lengths_exact(geometry, [0.21, 0.0, 0.0, 0.0, 0.0])
    stream(rig, ramp(rig.q_start, goal, 100))   # within the rack speed limit (step guard)
    rig.run(0.3)
    d = rig.drive
    assert d.state.state == DriveState.HOLDING and d.state.watchdog_tripped
    np.testing.assert_allclose(rig.positions(), goal, atol=2 * rig.scaling.metres_per_count)


def test_homing_sets_the_straight_arm_counts(rig, geometry):
    enabled(rig)
    away = rack_lengths_exact(geometry, [0.25, 1.5, 0.0, 0.0, 0.0])
    # Within the rack velocity limit (50 mm in 2 s): a faster stream runs ahead of the racks
    # by more than max_command_jump and is refused.
    stream(rig, ramp(rig.q_start, away, 500))
    result = rig.finish(rig.drive.home(0.2))
    assert result[0] is False and 'holding' in result[2]       # moving (ENABLED): refused
    rig.run(0.3)
    assert rig.finish(rig.drive.stop())[0]
    assert rig.finish(rig.drive.home(0.2)) == (True, 0, 'homed: straight at L = 0.2 m')
    home_counts = rig.scaling.to_counts(rack_lengths_exact(geometry, [0.2, 0, 0, 0, 0]))
    np.testing.assert_array_equal(rig.master.position, home_counts)
    assert rig.master.sdo_read(4, p402.MODES_DISPLAY) == p402.MODE_CSP
    rig.run(0.2)                                               # holds there
    np.testing.assert_array_equal(rig.master.position, home_counts)
    assert rig.drive.state.state == DriveState.HOLDING


def test_operations_refuse_while_one_is_in_progress(rig):
    first = rig.drive.enable()
    second = rig.drive.disable()
    assert second.done and second.result[1] == -12 and 'enable is in progress' in second.result[2]
    assert rig.finish(first)[0]


def test_sdo_timeout_and_abort_name_the_drive_and_object(rig):
    from dsbeam_control.can.master import SdoTimeoutError
    from dsbeam_control.can.protocol import SdoAbortError
    rig.emulation.set_silent(4)
    with pytest.raises(SdoTimeoutError, match=r'drive 4 did not answer SDO 0x6064:0 within'):
        rig.master.sdo_read(4, p402.POSITION_ACTUAL)
    rig.emulation.set_silent(4, False)
    with pytest.raises(SdoAbortError, match=r'drive 4 refused SDO 0x6064:0: .*read-only'):
        rig.master.sdo_write(4, p402.POSITION_ACTUAL, 0)
    with pytest.raises(SdoAbortError, match=r'object does not exist'):
        rig.master.sdo_read(4, (0x2345, 0, 4, False))
    assert rig.master.sdo_read(4, p402.MODES_DISPLAY) == p402.MODE_CSP    # still answers
