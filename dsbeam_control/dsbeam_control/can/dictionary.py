"""The object dictionary of the emulated rack drive (CiA 301 communication, CiA 402 profile).

One table says, for every (index, subindex), the data type, the access, whether it may be
mapped into an RPDO or a TPDO and its power-on value. The emulated drive serves it, NMT resets
restore it (communication area 0x1000 to 0x1FFF on reset communication, everything on reset
node), and :func:`eds_text` writes it as an EDS file (CiA 306) for other CANopen tools, such as
the ``canopen`` package the tests hold the drive against.

Records and arrays carry sub-index 0, "highest sub-index supported" (read-only), as CiA 301
requires; PDO mapping objects have a writable sub-index 0 (the number of mapped objects).
"""

import dataclasses

from . import cia402 as p402
from . import protocol as co

# Identity of the emulated drive (0x1018); the vendor id is of no registered vendor (CiA
# assigns them), so a master configured for a real drive's vendor refuses this one.
EMULATED_VENDOR_ID = 0x00000000
EMULATED_PRODUCT_CODE = 0x00D5BEA3
EMULATED_REVISION = 0x00010000
DEVICE_TYPE_SERVO = 0x00020192      # CiA 402, servo drive
SUPPORTED_MODES = 1 << 0 | 1 << 5 | 1 << 7 | 1 << 8   # 0x6502: pp, homing, csp, csv

# CiA 301 data types by (size, signed), for the EDS.
_DATA_TYPE = {(1, False): 0x0005, (2, False): 0x0006, (4, False): 0x0007,
              (1, True): 0x0002, (2, True): 0x0003, (4, True): 0x0004}


@dataclasses.dataclass(frozen=True)
class Entry:
    """One sub-object: name, size [bytes], signedness, access, PDO direction, power-on value.

    ``access`` is 'ro', 'rw' or 'const'; ``pdo`` is '' (not mappable), 'rx' (into RPDOs) or
    'tx' (into TPDOs).
    """

    name: str
    size: int
    signed: bool = False
    access: str = 'rw'
    pdo: str = ''
    default: int = 0

    @property
    def writable(self):
        """Whether an SDO download may write it."""
        return self.access == 'rw'


@dataclasses.dataclass
class Dictionary:
    """The entries of one drive and the names of its objects (for messages and the EDS)."""

    node_id: int
    entries: dict            # (index, subindex) -> Entry
    names: dict              # index -> object name
    kinds: dict              # index -> 'var', 'array' or 'record'
    rpdos: int               # PDO parameter records per direction
    tpdos: int

    def defaults(self, low=0x0000, high=0xFFFF):
        """Power-on values of the entries with ``low <= index <= high``."""
        return {key: e.default for key, e in self.entries.items() if low <= key[0] <= high}

    def has_object(self, index):
        """Whether an object of this index exists (any sub-index)."""
        return index in self.names


def _var(table, names, kinds, obj, name, **kw):
    index, subindex, size, signed = obj
    table[(index, subindex)] = Entry(name, size, signed, **kw)
    names[index], kinds[index] = name, 'var'


def _compound(table, names, kinds, index, name, subs, kind='record', count_access='const'):
    """A record or array: sub-index 0 is the highest sub-index supported."""
    table[(index, 0)] = Entry('highest sub-index supported', 1, access=count_access,
                              default=max(s for s, _ in subs))
    for sub, entry in subs:
        table[(index, sub)] = entry
    names[index], kinds[index] = name, kind


def drive_dictionary(node_id, rpdos=4, tpdos=4, serial=0, vendor_id=EMULATED_VENDOR_ID,
                     product_code=EMULATED_PRODUCT_CODE):
    """The object dictionary of one emulated drive with ``rpdos`` and ``tpdos`` PDO records."""
    co.check_node_id(node_id)
    if not (1 <= rpdos <= 4 and 1 <= tpdos <= 4):
        raise ValueError('an emulated drive has 1 to 4 RPDOs and TPDOs, got %r and %r'
                         % (rpdos, tpdos))
    t, names, kinds = {}, {}, {}
    _var(t, names, kinds, co.DEVICE_TYPE, 'device type', access='const',
         default=DEVICE_TYPE_SERVO)
    _var(t, names, kinds, co.ERROR_REGISTER, 'error register', access='ro', pdo='tx')
    _var(t, names, kinds, co.SYNC_COB_ID, 'COB-ID SYNC', default=co.SYNC_ID)
    _var(t, names, kinds, co.COMMUNICATION_CYCLE_PERIOD, 'communication cycle period')
    _var(t, names, kinds, co.EMCY_COB_ID, 'COB-ID EMCY', access='ro',
         default=co.EMCY_BASE + node_id)
    _compound(t, names, kinds, co.CONSUMER_HEARTBEAT_TIME[0], 'consumer heartbeat time',
              [(1, Entry('consumer heartbeat time 1', 4))], kind='array')
    _var(t, names, kinds, co.PRODUCER_HEARTBEAT_TIME, 'producer heartbeat time')
    _compound(t, names, kinds, co.IDENTITY, 'identity object', [
        (1, Entry('vendor-ID', 4, access='ro', default=vendor_id)),
        (2, Entry('product code', 4, access='ro', default=product_code)),
        (3, Entry('revision number', 4, access='ro', default=EMULATED_REVISION)),
        (4, Entry('serial number', 4, access='ro', default=serial or node_id))])
    _compound(t, names, kinds, co.ERROR_BEHAVIOUR, 'error behaviour', [
        (1, Entry('communication error', 1, default=0))], kind='array')
    for n in range(rpdos):
        _compound(t, names, kinds, co.RPDO_COMMUNICATION + n, 'RPDO%d communication' % (n + 1), [
            (1, Entry('COB-ID used by RPDO', 4, default=(co.RPDO_BASE[n] + node_id)
                      | co.COB_ID_INVALID)),
            (2, Entry('transmission type', 1, default=co.EVENT_DRIVEN_PROFILE))])
        _mapping(t, names, kinds, co.RPDO_MAPPING + n, 'RPDO%d mapping' % (n + 1))
    for n in range(tpdos):
        _compound(t, names, kinds, co.TPDO_COMMUNICATION + n, 'TPDO%d communication' % (n + 1), [
            (1, Entry('COB-ID used by TPDO', 4, default=(co.TPDO_BASE[n] + node_id)
                      | co.COB_ID_INVALID)),
            (2, Entry('transmission type', 1, default=co.EVENT_DRIVEN_PROFILE)),
            (3, Entry('inhibit time', 2)),
            (5, Entry('event timer', 2))])
        _mapping(t, names, kinds, co.TPDO_MAPPING + n, 'TPDO%d mapping' % (n + 1))
    _var(t, names, kinds, p402.ABORT_CONNECTION_OPTION, 'abort connection option code',
         default=p402.ABORT_CONNECTION_FAULT)
    _var(t, names, kinds, p402.ERROR_CODE, 'error code', access='ro', pdo='tx')
    _var(t, names, kinds, p402.CONTROLWORD, 'controlword', pdo='rx')
    _var(t, names, kinds, p402.STATUSWORD, 'statusword', access='ro', pdo='tx')
    _var(t, names, kinds, p402.QUICK_STOP_OPTION, 'quick stop option code',
         default=p402.QUICK_STOP_RAMP_TO_DISABLED)
    _var(t, names, kinds, p402.FAULT_REACTION_OPTION, 'fault reaction option code',
         default=p402.FAULT_REACTION_QUICK_STOP_RAMP)
    _var(t, names, kinds, p402.MODES_OF_OPERATION, 'modes of operation', pdo='rx')
    _var(t, names, kinds, p402.MODES_DISPLAY, 'modes of operation display', access='ro',
         pdo='tx')
    _var(t, names, kinds, p402.POSITION_ACTUAL, 'position actual value', access='ro', pdo='tx')
    _var(t, names, kinds, p402.VELOCITY_ACTUAL, 'velocity actual value', access='ro', pdo='tx')
    _var(t, names, kinds, p402.TARGET_POSITION, 'target position', pdo='rx')
    _var(t, names, kinds, p402.HOME_OFFSET, 'home offset')
    _compound(t, names, kinds, p402.SOFT_LIMIT_MIN[0], 'software position limit', [
        (1, Entry('min position limit', 4, True, default=-2 ** 31)),
        (2, Entry('max position limit', 4, True, default=2 ** 31 - 1))], kind='array')
    for obj, name in ((p402.MAX_PROFILE_VELOCITY, 'max profile velocity'),
                      (p402.PROFILE_VELOCITY, 'profile velocity'),
                      (p402.PROFILE_ACCELERATION, 'profile acceleration'),
                      (p402.PROFILE_DECELERATION, 'profile deceleration'),
                      (p402.QUICK_STOP_DECELERATION, 'quick stop deceleration')):
        _var(t, names, kinds, obj, name)
    _var(t, names, kinds, p402.HOMING_METHOD, 'homing method')
    _compound(t, names, kinds, p402.INTERPOLATION_PERIOD[0], 'interpolation time period', [
        (1, Entry('interpolation time period value', 1)),
        (2, Entry('interpolation time index', 1, True, default=-3))])
    _var(t, names, kinds, p402.TARGET_VELOCITY, 'target velocity', pdo='rx')
    _var(t, names, kinds, p402.SUPPORTED_DRIVE_MODES, 'supported drive modes', access='const',
         default=SUPPORTED_MODES)
    return Dictionary(node_id, t, names, kinds, rpdos, tpdos)


def _mapping(table, names, kinds, index, name):
    subs = [(sub, Entry('mapped object %d' % sub, 4)) for sub in range(1, 9)]
    _compound(table, names, kinds, index, name, subs, count_access='rw')
    table[(index, 0)] = Entry('number of mapped objects', 1, default=0)


def eds_text(dictionary):
    """The dictionary as an EDS file (CiA 306 INI text); $NODEID-relative COB-IDs."""
    d = dictionary
    lines = ['[FileInfo]', 'FileName=dsbeam_emulated_drive.eds', 'FileVersion=1',
             'Description=dsbeam emulated CiA 402 rack drive', 'EDSVersion=4.0', '',
             '[DeviceInfo]', 'VendorName=dsbeam (emulated)',
             'VendorNumber=0x%08X' % d.entries[(co.IDENTITY, 1)].default,
             'ProductName=dsbeam emulated rack drive',
             'ProductNumber=0x%08X' % d.entries[(co.IDENTITY, 2)].default,
             'RevisionNumber=0x%08X' % EMULATED_REVISION,
             'BaudRate_1000=1', 'SimpleBootUpSlave=1', 'SimpleBootUpMaster=0',
             'Granularity=8', 'GroupMessaging=0', 'NrOfRXPDO=%d' % d.rpdos,
             'NrOfTXPDO=%d' % d.tpdos, 'LSS_Supported=0', '']
    mandatory = [i for i in sorted(d.names) if i in (0x1000, 0x1001, 0x1018)]
    optional = [i for i in sorted(d.names) if i not in mandatory and i < 0x2000 or i >= 0x6000]
    for section, indices in (('MandatoryObjects', mandatory), ('OptionalObjects', optional)):
        lines += ['[%s]' % section, 'SupportedObjects=%d' % len(indices)]
        lines += ['%d=0x%04X' % (k, i) for k, i in enumerate(indices, start=1)] + ['']
    for index in sorted(d.names):
        subs = sorted(s for (i, s) in d.entries if i == index)
        if d.kinds[index] == 'var':
            lines += ['[%04X]' % index] + _eds_entry(d, d.entries[(index, 0)],
                                                     d.names[index]) + ['']
            continue
        lines += ['[%04X]' % index, 'ParameterName=%s' % d.names[index],
                  'ObjectType=0x%X' % (8 if d.kinds[index] == 'array' else 9),
                  'SubNumber=%d' % len(subs), '']
        for sub in subs:
            entry = d.entries[(index, sub)]
            lines += ['[%04Xsub%X]' % (index, sub)] + _eds_entry(d, entry, entry.name) + ['']
    return '\n'.join(lines)


def _eds_entry(d, entry, name):
    default = entry.default
    text = '0x%X' % default if default >= 0 else '%d' % default
    base = default & ~co.COB_ID_INVALID & co.COB_ID_MASK
    if name.startswith('COB-ID') and base & co.COB_NODE_MASK == d.node_id and base > 0x80:
        text = '$NODEID+0x%X' % ((default & ~co.COB_NODE_MASK) & 0xFFFFFFFF)
    return ['ParameterName=%s' % name, 'ObjectType=0x7',
            'DataType=0x%04X' % _DATA_TYPE[entry.size, entry.signed],
            'AccessType=%s' % entry.access, 'DefaultValue=%s' % text,
            'PDOMapping=%d' % bool(entry.pdo)]
