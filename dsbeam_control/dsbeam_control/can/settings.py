"""Parameters of can_driver: declaration with descriptors, validation, and building the parts.

Kept out of the node class so the validation and the wiring (bus, emulation, master, drive)
are plain code; every error names the parameter, the value and what is allowed.
"""

import dataclasses

import can
import numpy as np

from ..drive.commands import MAX_INCONSISTENCY
from ..drive.state import MAX_COMMAND_JUMP, RESUME_TOLERANCE
from ..kinematics import RACK_NAMES, rack_lengths_exact
from ..node_tools import declare_drive_guards
from ..parameters import Param, declare_table
from . import modes
from . import protocol as co
from .bus_budget import cycle_budget
from .driver import CanDrive
from .drives import DEFAULT_PORT, udp_bus_options
from .emulator import DriveEmulation
from .master import GIL_SWITCH_INTERVAL, CanMaster, CanStartupError, MasterConfig
from .pdo import CYCLIC_TPDO_BYTES, RPDO_BYTES, TPDO_BYTES, TPDO_EVENT_TIMER
from .protocol import SdoAbortError
from .units import RackScaling

FAULTS = ('drive_fault', 'silence', 'heartbeat_loss', 'restore', 'bus_off', 'malformed')


class SettingsError(ValueError):
    """A parameter value the driver cannot run with."""


CAN_PARAMETERS = (
    Param('geometry_file', '', 'arm geometry YAML; empty: default arm'),
    Param('interface', 'virtual', 'python-can interface: socketcan (or another python-can '
          'interface) on hardware, virtual with emulate:=true, udp_multicast to emulated drives '
          'in their own process (can_drives)'),
    Param('channel', 'dsbeam_can0', 'CAN channel (can0 on hardware; the multicast group of '
          'udp_multicast)'),
    Param('udp_port', DEFAULT_PORT, 'udp_multicast only: UDP port of the bus (one per arm)', 1,
          65535),
    Param('bitrate', 1000000, 'CAN bitrate [bit/s] (for the bus budget; set on the interface '
          'itself)', 10000, 1000000),
    Param('node_ids', [1, 2, 3, 4, 5, 6], 'CANopen node ids of the drives of rack_p0 .. rack_c2'),
    Param('rate', 250.0, 'control (SYNC) rate [Hz]', 10.0, 1000.0),
    Param('mode', 'csp', 'CiA 402 mode of operation: '
          + ', '.join('%s (%s)' % (n, modes.MODES[n].description)
                      for n in modes.commandable_names()), choices=modes.commandable_names()),
    Param('emulate', False, 'emulated drives in this process'),
    Param('pinion_radius', 0.0, 'pinion pitch radius [m]; 0: geometry', 0.0, 0.1),
    Param('gear_ratio', 1.0, 'motor turns per pinion turn', 1e-3, 1e4),
    Param('encoder_resolution', 0, 'encoder counts per motor turn; 0: the geometry '
          'encoder_counts', 0, 2 ** 24),
    Param('rack_sign', [1, 1, 1, 1, 1, 1], 'motor direction that extends each rack: +1 or -1'),
    Param('rack_offset', [0, 0, 0, 0, 0, 0], 'counts at rack position 0, per rack'),
    Param('position_min', [0.0] * 6, 'software limit per rack [m]; all zero: derived from the '
          'geometry'),
    Param('position_max', [0.0] * 6, 'software limit per rack [m]; all zero: derived from the '
          'geometry'),
    Param('heartbeat_period', 0.05, 'drive heartbeat period [s]', 0.005, 1.0),
    Param('heartbeat_timeout', 0.2, 'a silent drive is lost after [s]', 0.01, 5.0),
    Param('feedback_timeout', 0.1, 'no TPDO feedback for [s]: fault', 0.005, 5.0),
    Param('sdo_timeout', 0.1, 'per SDO transfer [s]', 0.001, 5.0),
    Param('boot_timeout', 5.0, 'start-up: every drive boots up within [s] (NMT reset '
          'communication repeated meanwhile)', 0.1, 60.0),
    Param('master_node_id', 127, "node id of the master's own heartbeat (no drive's)", 1, 127),
    Param('master_heartbeat_period', 0.05, "the master's heartbeat period [s]", 0.005, 1.0),
    Param('master_heartbeat_timeout', 0.25, 'consumer heartbeat time written to every drive '
          '(0x1016): a drive that misses the master this long quick-stops [s]', 0.01, 65.0),
    Param('vendor_id', 0, 'vendor id (0x1018:1) every drive must report; 0: any', 0,
          2 ** 32 - 1),
    Param('product_code', 0, 'product code (0x1018:2) every drive must report; 0: any', 0,
          2 ** 32 - 1),
    Param('watchdog_timeout', 0.2, 'command timeout [s]', 0.01, 10.0, read_only=False),
    Param('bus_load_ceiling', 0.5, 'largest worst-case bus load [1]', 0.01, 1.0),
    Param('home_length', 0.2, 'homing: straight arm at this L [m]', 0.0, 10.0),
    Param('initial_length', 0.2, 'emulate: straight at start-up [m]', 0.0, 10.0),
    Param('gil_switch_interval', GIL_SWITCH_INTERVAL, "the process's interpreter switch "
          'interval [s] (sys.setswitchinterval): bounds how long a thread waits for the GIL',
          1e-5, 0.1),
)


def declare_parameters(node, on_change):
    """Declare every parameter of can_driver (all read-only but watchdog_timeout)."""
    declare_table(node, CAN_PARAMETERS, on_change)
    declare_drive_guards(node)


def default_limits(geometry):
    """Software limits (6, 2) [m]: every rack length the arm can reach (ArmGeometry)."""
    return geometry.rack_length_range()


def driver_budget(bitrate, heartbeat_period, master_heartbeat_period=None):
    """The bus budget of the driver's PDO mapping (pdo.py) for six drives."""
    periodic = [(n, ms / 1000.0) for n, ms in zip(TPDO_BYTES, TPDO_EVENT_TIMER, strict=True)
                if ms]
    return cycle_budget(RPDO_BYTES, CYCLIC_TPDO_BYTES, 6, bitrate, heartbeat_period, periodic,
                        master_heartbeat_period)


@dataclasses.dataclass
class DriverSettings:
    """Validated parameters of the driver and what follows from them."""

    geometry: object
    interface: str
    channel: str
    bitrate: int
    node_ids: tuple
    rate: float
    mode_name: str
    emulate: bool
    udp_port: int
    scaling: RackScaling
    limits: np.ndarray
    config: MasterConfig
    budget: object
    bus_load_ceiling: float
    watchdog_timeout: float
    home_length: float
    initial_length: float
    # (resume_tolerance, max_command_jump, max_inconsistency) [m]: drive/state.py, commands.py
    guards: tuple = (RESUME_TOLERANCE, MAX_COMMAND_JUMP, MAX_INCONSISTENCY)

    @classmethod
    def from_node(cls, node, geometry):
        """Read and check the node's parameters; raise SettingsError with the reason."""
        def get(name):
            return node.get_parameter(name).value
        return cls.build(geometry, {name: get(name) for name in (
            'interface', 'channel', 'udp_port', 'bitrate', 'node_ids', 'rate', 'mode', 'emulate',
            'pinion_radius', 'gear_ratio', 'encoder_resolution', 'rack_sign', 'rack_offset',
            'position_min', 'position_max', 'heartbeat_period', 'heartbeat_timeout',
            'feedback_timeout', 'sdo_timeout', 'watchdog_timeout', 'bus_load_ceiling',
            'boot_timeout', 'master_node_id', 'master_heartbeat_period',
            'master_heartbeat_timeout',
            'vendor_id', 'product_code',
            'home_length', 'initial_length', 'resume_tolerance', 'max_command_jump',
            'max_inconsistency')})

    @classmethod
    def build(cls, geometry, p):
        """Settings from a dict of parameter values (the node's or a test's; else defaults)."""
        p = {**{row.name: row.default for row in CAN_PARAMETERS}, **p}
        if p['mode'] not in modes.commandable_names():
            raise SettingsError('mode must be one of %s, got %r' % (
                ', '.join(modes.commandable_names()), p['mode']))
        if p['emulate'] and p['interface'] != 'virtual':
            raise SettingsError('emulate needs interface virtual (the emulated drives live in '
                                'this process), got %r' % (p['interface'],))
        node_ids = tuple(int(v) for v in p['node_ids'])
        try:
            scaling = RackScaling(p['pinion_radius'] or geometry.pinion_radius, p['gear_ratio'],
                                  p['encoder_resolution'] or geometry.encoder_counts,
                                  list(p['rack_sign']), list(p['rack_offset']))
        except ValueError as exc:
            raise SettingsError(str(exc)) from None
        limits = default_limits(geometry)
        low, high = np.asarray(p['position_min'], float), np.asarray(p['position_max'], float)
        if low.shape != (6,) or high.shape != (6,):
            raise SettingsError('position_min and position_max need 6 entries, got %d and %d'
                                % (low.size, high.size))
        if np.any(low) or np.any(high):
            if not np.all(low < high):
                raise SettingsError('position_min %s must be below position_max %s per rack'
                                    % (low, high))
            limits = np.stack([low, high], axis=1)
        for length_name in ('home_length', 'initial_length'):
            length = p[length_name]
            if not geometry.length_min <= length <= geometry.length_max:
                raise SettingsError('%s %.6g m is outside the arm [%g, %g] m' % (
                    length_name, length, geometry.length_min, geometry.length_max))
        counts_limits = [tuple(sorted(scaling.to_counts(limits[:, k])[j] for k in (0, 1)))
                         for j in range(6)]
        cpm = scaling.counts_per_metre
        try:
            config = MasterConfig(
                node_ids, p['rate'], modes.MODES[p['mode']].code, p['heartbeat_period'],
                p['heartbeat_timeout'], p['feedback_timeout'], p['sdo_timeout'],
                soft_limits=tuple(counts_limits),
                # The drives' own limits sit 20 % above the rack limits: the driver's are tighter.
                max_velocity=int(1.2 * geometry.rack_max_velocity * cpm),
                profile_velocity=int(geometry.rack_max_velocity * cpm),
                profile_acceleration=int(geometry.rack_max_acceleration * cpm),
                quick_stop_deceleration=int(geometry.rack_max_acceleration * cpm),
                boot_timeout=float(p['boot_timeout']), master_node_id=int(p['master_node_id']),
                master_heartbeat_period=float(p['master_heartbeat_period']),
                master_heartbeat_timeout=float(p['master_heartbeat_timeout']),
                vendor_id=int(p['vendor_id']), product_code=int(p['product_code']))
            budget = driver_budget(p['bitrate'], p['heartbeat_period'],
                                   p['master_heartbeat_period'])
            budget.check_rate(p['rate'], p['bus_load_ceiling'])
        except ValueError as exc:
            raise SettingsError(str(exc)) from None
        return cls(geometry, p['interface'], p['channel'], int(p['bitrate']), node_ids,
                   float(p['rate']), p['mode'], bool(p['emulate']), int(p['udp_port']), scaling,
                   limits, config,
                   budget, p['bus_load_ceiling'], p['watchdog_timeout'], p['home_length'],
                   p['initial_length'], (p.get('resume_tolerance', RESUME_TOLERANCE),
                                         p.get('max_command_jump', MAX_COMMAND_JUMP),
                                         p.get('max_inconsistency', MAX_INCONSISTENCY)))

    def open_bus(self):
        """A new python-can bus on the configured interface and channel."""
        if self.interface == 'virtual':
            kwargs = {'receive_own_messages': False}
        elif self.interface == 'udp_multicast':
            kwargs = udp_bus_options(self.udp_port)      # loopback only: hop limit 0
        else:
            kwargs = {'bitrate': self.bitrate}
        return can.Bus(interface=self.interface, channel=self.channel, **kwargs)

    def start(self):
        """Emulated drives (if asked), the started master and the drive.

        Raises SettingsError if the bus or the drives do not come up.
        """
        emulation = None
        if self.emulate:
            q0 = rack_lengths_exact(self.geometry, [self.initial_length, 0, 0, 0, 0])
            emulation = DriveEmulation(self.channel, self.node_ids, self.scaling.to_counts(q0),
                                       max_velocity=self.config.max_velocity)
        master = None
        try:
            master = CanMaster(self.open_bus, self.config)
            master.start_up()
        except (CanStartupError, SdoAbortError, can.CanError, OSError, ValueError) as exc:
            if master is not None:
                master.close()
            if emulation is not None:
                emulation.close()
            raise SettingsError('drives did not come up on %s %s: %s'
                                % (self.interface, self.channel, exc)) from None
        drive = CanDrive(master, self.geometry, self.scaling, self.limits, self.watchdog_timeout,
                         *self.guards)
        return emulation, master, drive

    def inject(self, emulation, fault, rack, error_code):
        """Inject a fault into the emulation; return what was done (ValueError if invalid)."""
        if fault not in FAULTS:
            raise ValueError('fault must be one of %s, got %r' % (', '.join(FAULTS), fault))
        if fault == 'bus_off':
            emulation.send_raw(co.CAN_ERR_BUSOFF, bytes(8), is_error_frame=True)
            return 'bus-off error frame sent'
        if fault == 'malformed':
            nid = self.node_ids[0]
            no_drive = 0x123           # an identifier of no CANopen object of any drive here
            for cob, data in ((co.TPDO_BASE[0] + nid, b'\x01\x02'),
                              (co.TPDO_BASE[1] + nid, bytes(7)),
                              (co.HEARTBEAT_BASE + nid, b'\x33'), (co.EMCY_BASE + nid, b'\x01'),
                              (no_drive, b'x'), (co.SDO_TX_BASE + nid, bytes(3))):
                emulation.send_raw(cob, data, is_extended_id=False)
            emulation.send_raw(0x1ABCDEF, b'\x00', is_extended_id=True)
            return '7 malformed or unexpected frames sent'
        if rack not in RACK_NAMES:
            raise ValueError('rack must be one of %s, got %r' % (', '.join(RACK_NAMES), rack))
        nid = self.node_ids[RACK_NAMES.index(rack)]
        if fault == 'drive_fault':
            emulation.inject_fault(nid, error_code or co.EMCY_OVER_CURRENT)
        elif fault == 'silence':
            emulation.set_silent(nid, True)
        elif fault == 'heartbeat_loss':
            emulation.set_heartbeat_lost(nid, True)
        else:
            emulation.set_silent(nid, False)
            emulation.set_heartbeat_lost(nid, False)
        return '%s injected on %s (node %d)' % (fault, rack, nid)
