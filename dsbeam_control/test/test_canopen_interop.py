"""Our CANopen code held against an independent stack: the ``canopen`` package (2.4.1, pinned).

Both ways, on private python-can virtual buses:

- canopen's master (SDO client, PDO configuration, ``BaseNode402``) against our emulated drives,
  from the EDS our drives publish (parsed by canopen's own EDS reader);
- our master against slaves built on canopen's ``LocalNode`` (its SDO server and NMT slave),
  with a small CiA 402 state machine and PDO handling written here, not shared with ours.
"""

import itertools
import struct
import threading
import time

import canopen
import numpy as np
import pytest
from can_helpers import Rig
from dsbeam_control.can import cia402 as p402
from dsbeam_control.can import protocol as co
from dsbeam_control.can.dictionary import EMULATED_PRODUCT_CODE, drive_dictionary, eds_text
from dsbeam_control.can.emulator import DriveEmulation
from dsbeam_control.can.master import CanMaster, MasterConfig
from dsbeam_control.drive.state import DriveState

_channels = itertools.count()


def _eds(tmp_path, node_id=1, rpdos=4, tpdos=4):
    path = tmp_path / ('drive_%d_%d_%d.eds' % (node_id, rpdos, tpdos))
    path.write_text(eds_text(drive_dictionary(node_id, rpdos, tpdos)))
    return str(path)


@pytest.fixture
def canopen_master(tmp_path):
    """The canopen Network and a BaseNode402 of drive 1, against two emulated drives."""
    channel = 'dsbeam_canopen_%d' % next(_channels)
    emulation = DriveEmulation(channel, (1, 2), [1000, 2000], max_velocity=50000)
    network = canopen.Network()
    network.connect(interface='virtual', channel=channel, receive_own_messages=False)
    node = canopen.BaseNode402(1, _eds(tmp_path))
    network.add_node(node)
    yield network, node, emulation
    network.disconnect()
    emulation.close()


def test_canopen_reads_our_eds_and_every_object_of_the_drive(canopen_master):
    network, node, emulation = canopen_master
    od = node.object_dictionary
    assert od[0x1018][2].default == EMULATED_PRODUCT_CODE
    assert node.sdo[0x1018][1].raw == 0 and node.sdo[0x1018][2].raw == EMULATED_PRODUCT_CODE
    assert node.sdo[0x1000].raw == 0x00020192
    read = 0
    for obj in od.values():
        entries = obj.values() if hasattr(obj, 'values') else [obj]
        for var in entries:
            if var.readable:
                value = node.sdo[obj.index][var.subindex].raw if hasattr(obj, 'values') else (
                    node.sdo[obj.index].raw)
                assert value == emulation.drives[1].od[(obj.index, var.subindex)] & (
                    (1 << len(var)) - 1) or var.data_type in (2, 3, 4), (hex(obj.index), var)
                read += 1
    assert read > 60
    with pytest.raises(canopen.SdoAbortedError) as info:
        node.sdo.upload(0x1018, 9)
    assert info.value.code == co.ABORT_NO_SUBINDEX
    with pytest.raises(canopen.SdoAbortedError) as info:
        node.sdo.download(0x1000, 0, b'\0\0\0\0')
    assert info.value.code == co.ABORT_READ_ONLY


def _map(pdo, indices, transmission, event_timer=None):
    pdo.clear()
    for index in indices:
        pdo.add_variable(index)
    pdo.trans_type = transmission
    if event_timer is not None:
        pdo.event_timer = event_timer
    pdo.enabled = True


def test_canopen_configures_pdos_and_walks_the_402_state_machine(canopen_master):
    network, node, emulation = canopen_master
    node.nmt.send_command(co.NMT_RESET_COMMUNICATION)
    node.nmt.wait_for_bootup(2.0)
    node.tpdo.read()
    node.rpdo.read()
    # The statusword and mode display on change; the controlword and mode on reception.
    _map(node.tpdo[1], (0x6041, 0x6061), 255, event_timer=50)
    _map(node.tpdo[2], (0x6064,), 1)
    _map(node.rpdo[1], (0x6040, 0x6060), 255)
    _map(node.rpdo[2], (0x607A,), 1)
    node.tpdo.save()
    node.rpdo.save()
    # Over 64 bits: canopen's save meets the drive's refusal.
    node.tpdo[3].clear()
    for index in (0x6064, 0x606C, 0x6041):
        node.tpdo[3].add_variable(index)
    node.tpdo[3].enabled = False
    with pytest.raises(canopen.SdoAbortedError) as info:
        node.tpdo[3].save()
    assert info.value.code == co.ABORT_MAPPING_LENGTH
    node.setup_402_state_machine(read_pdos=True)      # reads the mapping back over SDO
    node.nmt.state = 'OPERATIONAL'
    network.sync.start(0.004)
    try:
        node.op_mode = 'CYCLIC SYNCHRONOUS POSITION'
        assert node.op_mode == 'CYCLIC SYNCHRONOUS POSITION'
        node.state = 'OPERATION ENABLED'
        assert node.state == 'OPERATION ENABLED'
        assert emulation.drives[1].power == p402.PowerState.OPERATION_ENABLED
        node.rpdo[2]['target position'].raw = 1500
        node.rpdo[2].transmit()
        node.tpdo[2].wait_for_reception(1.0)
        deadline = time.monotonic() + 2.0
        while node.tpdo[2]['position actual value'].raw != 1500:
            assert time.monotonic() < deadline, node.tpdo[2]['position actual value'].raw
            node.tpdo[2].wait_for_reception(0.1)
        node.state = 'QUICK STOP ACTIVE'
        assert node.state == 'QUICK STOP ACTIVE'
        node.state = 'SWITCH ON DISABLED'
        assert emulation.drives[1].power == p402.PowerState.SWITCH_ON_DISABLED
    finally:
        network.sync.stop()


def test_canopen_heartbeat_consumer_on_our_drive_stops_it_when_the_master_goes(canopen_master):
    network, node, emulation = canopen_master
    node.nmt.send_command(co.NMT_RESET_COMMUNICATION)
    node.nmt.wait_for_bootup(2.0)
    node.sdo[0x1016][1].raw = 0x7F << 16 | 100
    node.sdo[0x1017].raw = 50                                        # its own heartbeat
    node.sdo[0x6007].raw = 3
    node.sdo[0x605A].raw = 6
    beat = network.send_periodic(0x77F, [5], 0.02)
    try:
        node.nmt.state = 'OPERATIONAL'
        for word in (0x06, 0x07, 0x0F):
            node.sdo[0x6040].raw = word
        assert node.sdo[0x6041].raw & 0x6F == 0x27                    # operation enabled
        time.sleep(0.3)                                                # beats keep it
        assert node.sdo[0x6041].raw & 0x6F == 0x27
    finally:
        beat.stop()
    time.sleep(0.3)
    assert node.sdo[0x6041].raw & 0x6F == 0x07                        # quick stop active
    assert node.sdo[0x1001].raw & 0x10                                 # communication error
    node.nmt.wait_for_heartbeat(1.0)
    assert node.nmt.state == 'PRE-OPERATIONAL'                         # 0x1029:1 = 0


# ------------------------------------------------------------------ our master, their slaves
class LocalDrive:
    """A CiA 402 slave on canopen's LocalNode: its SDO server and NMT; PDOs and power here."""

    _TRANSITIONS = {  # (state, command) -> state; commands by the CiA 402 table
        ('switch_on_disabled', 'shutdown'): 'ready', ('ready', 'switch_on'): 'switched_on',
        ('ready', 'enable'): 'enabled', ('switched_on', 'enable'): 'enabled',
        ('switched_on', 'shutdown'): 'ready', ('enabled', 'shutdown'): 'ready',
        ('enabled', 'switch_on'): 'switched_on', ('enabled', 'quick_stop'): 'quick_stop',
        ('quick_stop', 'enable'): 'enabled'}
    _STATUS = {'switch_on_disabled': 0x0250, 'ready': 0x0231, 'switched_on': 0x0233,
               'enabled': 0x0237, 'quick_stop': 0x0217}

    def __init__(self, network, node_id, eds):
        self.node = canopen.LocalNode(node_id, eds)
        self.id = node_id
        network.add_node(self.node)
        self.network = network
        self.state, self.position, self.pending = 'switch_on_disabled', 10 * node_id, {}
        self.lock = threading.Lock()
        self.subscribed = set()
        network.subscribe(0x80, self._on_sync)
        # canopen's NmtSlave changes state on a reset but sends no boot-up (CiA 301 wants
        # one): the slave written here does.
        network.subscribe(0, self._on_nmt)
        self.node.add_write_callback(self._on_write)
        self.node.nmt.send_command(0x82)

    def _on_nmt(self, can_id, data, timestamp):
        if data[0] in (0x81, 0x82) and data[1] in (0, self.id):
            for cob in self.subscribed:
                self.network.unsubscribe(cob & 0x7FF)
            self.subscribed.clear()
            self.node.nmt.send_command(data[0])             # INITIALISING: the boot-up

    def _value(self, index, sub, fmt):
        return struct.unpack('<' + fmt, self.node.get_data(index, sub))[0]

    def _mapping(self, base, n):
        count = self._value(base + n, 0, 'B')
        return [self._value(base + n, k, 'I') for k in range(1, count + 1)]

    def _on_write(self, index, subindex, od, data):
        if 0x1400 <= index < 0x1402 and subindex == 1:
            cob = struct.unpack('<I', data)[0]
            if not cob & 0x80000000 and cob not in self.subscribed:
                self.subscribed.add(cob)
                self.network.subscribe(cob & 0x7FF, self._on_rpdo(index - 0x1400))

    def _on_rpdo(self, n):
        def receive(can_id, data, timestamp):
            offset = 0
            with self.lock:
                for entry in self._mapping(0x1600, n):
                    index, size = entry >> 16, (entry & 0xFF) // 8
                    self.pending[index] = int.from_bytes(data[offset:offset + size], 'little',
                                                         signed=index != 0x6040)
                    offset += size
        return receive

    @staticmethod
    def _command(word):
        if word & 0x87 == 0x06:
            return 'shutdown'
        if word & 0x8F == 0x07:
            return 'switch_on'
        if word & 0x8F == 0x0F:
            return 'enable'
        if word & 0x06 == 0x02:
            return 'quick_stop'
        return 'disable' if not word & 0x02 else None

    def _on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != 'OPERATIONAL':
            return
        with self.lock:
            word = self.pending.pop(0x6040, None)
            target = self.pending.pop(0x607A, None)
        if word is not None:
            command = self._command(word)
            self.state = ('switch_on_disabled' if command == 'disable' else
                          self._TRANSITIONS.get((self.state, command), self.state))
        if target is not None and self.state == 'enabled':
            self.position = target                           # CSP: follows at once
        values = {0x6041: self._STATUS[self.state], 0x6064: self.position, 0x606C: 0}
        for n, cob in ((0, 0x180 + self.id), (1, 0x280 + self.id)):
            frame = b''
            for entry in self._mapping(0x1A00, n):
                index, size = entry >> 16, (entry & 0xFF) // 8
                frame += values[index].to_bytes(size, 'little', signed=index != 0x6041)
            if frame:
                self.network.send_message(cob, frame)


def test_our_master_runs_drives_built_on_canopens_local_node(geometry, tmp_path):
    rig = Rig(geometry, drive_ids=(1,))                  # our bus and master; no emulated drives
    rig.emulation.close()
    network = canopen.Network()
    network.connect(interface='virtual', channel=rig.channel, receive_own_messages=False)
    try:
        drives = [LocalDrive(network, nid, _eds(tmp_path, nid, 2, 2))
                  for nid in rig.master.node_ids]
        rig.master.start_up()                            # two RPDOs and two TPDOs each
        assert rig.master.pdo_records == {nid: (2, 2) for nid in rig.master.node_ids}
        for d in drives:                                 # the safety net, written over SDO
            assert d._value(0x1016, 1, 'I') == 127 << 16 | 250
            assert d._value(0x6007, 0, 'h') == 3 and d._value(0x605A, 0, 'h') == 6
            assert d._value(0x1600, 1, 'I') == 0x60400010
        from dsbeam_control.can.driver import CanDrive
        rig.drive = CanDrive(rig.master, geometry, rig.scaling, rig.limits, 0.2)
        rig.run(0.1)
        assert rig.finish(rig.drive.enable())[0]
        assert all(d.state == 'enabled' for d in drives)
        np.testing.assert_array_equal(rig.master.position, [10 * n for n in range(1, 7)])
        assert rig.drive.state.state == DriveState.HOLDING
        assert rig.finish(rig.drive.disable())[0]
        assert all(d.state == 'switch_on_disabled' for d in drives)
    finally:
        network.disconnect()
        rig.master.close()


def test_our_master_reads_an_expedited_upload_without_size_from_a_foreign_server(tmp_path):
    # canopen's SdoServer answers with the size indicated; a server that leaves it out (e = 1,
    # s = 0, allowed by CiA 301) is answered here by hand on the same bus.
    import can
    channel = 'dsbeam_canopen_%d' % next(_channels)
    config = MasterConfig((1, 2, 3, 4, 5, 6), 250.0)
    master = CanMaster(lambda: can.Bus(interface='virtual', channel=channel,
                                       receive_own_messages=False), config)
    server = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)

    def answer():
        msg = server.recv(2.0)
        if msg is not None and msg.arbitration_id == 0x603:
            server.send(can.Message(arbitration_id=0x583, is_extended_id=False, data=bytes(
                (0x42, 0x41, 0x60, 0x00, 0x37, 0x02, 0x00, 0x00))))
    thread = threading.Thread(target=answer)
    thread.start()
    try:
        assert master.sdo_read(3, p402.STATUSWORD) == 0x0237
    finally:
        thread.join(3.0)
        master.close()
        server.shutdown()
