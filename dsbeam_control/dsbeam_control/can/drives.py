"""``can_drives``: emulated CiA 402 rack drives as a device of their own, in their own process.

Real drives are separate devices: this executable runs the emulated drives (``emulator.py``)
on a python-can ``udp_multicast`` bus, so the master (``can_driver``) talks to them across
processes as it would across a cable, and either side can be killed or restarted apart from
the other. No ROS node: a device has none.

    ros2 run dsbeam_control can_drives --channel 239.74.163.2 --port 43113
    ros2 run dsbeam_control can_drives --node-ids 4 5 6 -p initial_length:=0.25
    ros2 run dsbeam_control can_drives --eds drive.eds      # the drives' EDS, then exit

The frames stay on this host: the multicast hop limit is 0 (loopback only). It prints one JSON
line per device event (boot-up, lost master, power state changes, standstill after braking)
with the time (CLOCK_MONOTONIC, comparable across processes), the node, the motor position and
velocity [counts, counts/s]. SIGINT or SIGTERM end it; SIGKILL is a power loss.
"""

import argparse
import json
import os
import signal
import sys
import threading

import yaml

from ..drive.commands import MAX_INCONSISTENCY
from ..drive.state import MAX_COMMAND_JUMP, RESUME_TOLERANCE
from ..kinematics import ArmGeometry, GeometryError, rack_lengths_exact
from .dictionary import drive_dictionary, eds_text
from .emulator import DriveEmulation

DEFAULT_GROUP = '239.74.163.2'       # an administratively scoped IPv4 multicast group
DEFAULT_PORT = 43113                 # python-can's udp_multicast default


def udp_bus_options(port):
    """python-can arguments of a udp_multicast bus that stays on this host."""
    return {'port': int(port), 'hop_limit': 0, 'fd': False}


def read_driver_parameters(path, overrides):
    """can_driver's parameters from a ROS parameter file and ``name:=value`` overrides."""
    from .settings import CAN_PARAMETERS
    values = {row.name: row.default for row in CAN_PARAMETERS}
    # The drive guards' defaults (node_tools.DRIVE_GUARDS declares them from these; no rclpy
    # import in the drives' process).
    values.update({'resume_tolerance': RESUME_TOLERANCE, 'max_command_jump': MAX_COMMAND_JUMP,
                   'max_inconsistency': MAX_INCONSISTENCY})
    if path:
        with open(path) as f:
            document = yaml.safe_load(f) or {}
        for key, section in document.items():
            if isinstance(section, dict) and str(key).endswith('can_driver'):
                values.update(section.get('ros__parameters', {}))
    for text in overrides:
        name, sep, value = text.partition(':=')
        if not sep or name not in values:
            raise ValueError('-p takes name:=value of a can_driver parameter, got %r' % text)
        values[name] = yaml.safe_load(value)
    return values


def _parser():
    p = argparse.ArgumentParser(prog='can_drives', allow_abbrev=False, description=(
        'Emulated CiA 402 rack drives on a udp_multicast CAN bus (a device of their own).'))
    p.add_argument('--interface', default='udp_multicast', choices=('udp_multicast',),
                   help='python-can interface (default %(default)s)')
    p.add_argument('--channel', default=DEFAULT_GROUP,
                   help='multicast group of the bus (default %(default)s)')
    p.add_argument('--port', type=int, default=DEFAULT_PORT,
                   help='UDP port of the bus (default %(default)s); one per arm')
    p.add_argument('--node-ids', type=int, nargs='+', default=None,
                   help="the drives' node ids (default: can_driver's node_ids, all six)")
    p.add_argument('--params-file', default='',
                   help="can_driver's parameter file (scaling, node ids, initial_length)")
    p.add_argument('-p', dest='params', action='append', default=[], metavar='NAME:=VALUE',
                   help='a can_driver parameter, as with --ros-args -p')
    p.add_argument('--pdos', type=int, nargs=2, default=(4, 4), metavar=('RPDOS', 'TPDOS'),
                   help='PDO records each drive has (default 4 4)')
    p.add_argument('--priority', type=int, default=0,
                   help='SCHED_FIFO priority of the serving thread (0: normal scheduling)')
    p.add_argument('--eds', default='', metavar='FILE',
                   help="write the drives' EDS (CiA 306) to FILE and exit")
    return p


def build(args):
    """The emulation's arguments from the command line; raises ValueError with the reason."""
    from .settings import DriverSettings, SettingsError
    values = read_driver_parameters(args.params_file, args.params)
    try:
        path = values['geometry_file']
        geometry = ArmGeometry.load(path) if path else ArmGeometry.default()
        values['emulate'], values['interface'] = False, 'udp_multicast'
        settings = DriverSettings.build(geometry, values)
    except (GeometryError, SettingsError) as exc:
        raise ValueError(str(exc)) from None
    node_ids = tuple(args.node_ids or settings.node_ids)
    unknown = sorted(set(node_ids) - set(settings.node_ids))
    if unknown:
        raise ValueError('node ids %s are not in node_ids %s' % (unknown,
                                                                 list(settings.node_ids)))
    q0 = rack_lengths_exact(geometry, [settings.initial_length, 0, 0, 0, 0])
    counts = settings.scaling.to_counts(q0)
    positions = [int(counts[settings.node_ids.index(n)]) for n in node_ids]
    rpdos, tpdos = args.pdos
    drive_dictionary(node_ids[0], rpdos, tpdos)        # the PDO counts checked once here
    return node_ids, positions, settings.config.max_velocity, (rpdos, tpdos)


def _print_event(drive, name, now, detail):
    line = {'t': now, 'node': drive.node_id, 'event': name, 'position': round(drive.position),
            'velocity': round(drive.velocity), 'state': drive.power.name}
    if detail:
        line['detail'] = detail
    print(json.dumps(line), flush=True)


def main(argv=None):
    """Run the emulated drives until SIGINT or SIGTERM; the exit code."""
    args = _parser().parse_args(argv)
    try:
        node_ids, positions, max_velocity, (rpdos, tpdos) = build(args)
    except (ValueError, OSError) as exc:
        print('can_drives: %s' % exc, file=sys.stderr)
        return 2
    if args.eds:
        with open(args.eds, 'w') as f:
            f.write(eds_text(drive_dictionary(node_ids[0], rpdos, tpdos)))
        print(json.dumps({'eds': os.path.abspath(args.eds), 'node': node_ids[0]}))
        return 0
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        emulation = DriveEmulation(args.channel, node_ids, positions, interface=args.interface,
                                   bus_options=udp_bus_options(args.port),
                                   max_velocity=max_velocity, rpdos=rpdos, tpdos=tpdos,
                                   on_event=_print_event, priority=args.priority)
    except Exception as exc:   # noqa: BLE001 - any bus that does not open: one line, exit 1
        print('can_drives: the bus %s %s port %d did not open: %s' % (
            args.interface, args.channel, args.port, exc), file=sys.stderr)
        return 1
    print(json.dumps({'ready': list(node_ids), 'channel': args.channel, 'port': args.port,
                      'scheduling': emulation.scheduling}), flush=True)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        emulation.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
