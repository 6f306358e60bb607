"""``dsbeam``: the command line of the stack (kinematics on JSON lines, reports)."""

import argparse
import os
import sys

from ..kinematics import ArmGeometry, KinematicsError, describe_tiers, make_tier
from ..kinematics.tiers import DEFAULT_TIER, TIER_NAMES
from . import kin


class _Parser(argparse.ArgumentParser):
    """No option is reached by an abbreviation (``--tol`` is not ``--tolerance-counts``)."""

    def __init__(self, *args, **kwargs):
        kwargs['allow_abbrev'] = False
        super().__init__(*args, **kwargs)


class _Removed(argparse.Action):
    """An option an earlier release had: refused, naming its replacement and its unit.

    Without it argparse would call the old name unknown, and before allow_abbrev=False it
    silently took ``--tolerance 1e-3`` as ``--tolerance-counts 0.001``.
    """

    def __init__(self, option_strings, dest, replacement='', **kwargs):
        kwargs.update(nargs='?', help=argparse.SUPPRESS, default=argparse.SUPPRESS)
        super().__init__(option_strings, dest, **kwargs)
        self.replacement = replacement

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error('%s was removed: %s' % (option_string, self.replacement))


def _removed(parser, option, replacement):
    parser.add_argument(option, action=_Removed, replacement=replacement)


def _command(sub, name, **kwargs):
    """A subcommand's parser: no option of it is reached by an abbreviation either."""
    return sub.add_parser(name, allow_abbrev=False, **kwargs)


def _parser():
    parser = _Parser(prog='dsbeam', description=__doc__)
    parser.set_defaults(namespace=None)      # the commands with --namespace set it
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)
    k = _command(sub, 'kin', help='kinematics on JSON lines (stdin -> stdout)',
                 description=kin.__doc__, formatter_class=argparse.RawTextHelpFormatter)
    k.add_argument('operation', nargs='?', choices=kin.OPERATIONS)
    k.add_argument('--tier', default=DEFAULT_TIER, choices=TIER_NAMES,
                   help='model tier (default %(default)s)')
    k.add_argument('--geometry', metavar='FILE', help='arm geometry YAML (default: embedded arm)')
    k.add_argument('--list-tiers', action='store_true', help='list the tiers and exit')
    k.add_argument('--physics', default='continuous', choices=kin.PHYSICS,
                   help='statics: the continuous tiers or the disk-resolved model '
                        '(default %(default)s)')
    _ros_parsers(sub)
    _design_parser(sub)
    r = _command(sub, 'report', help='kinematics report of the arm (text)')
    r.add_argument('--geometry', metavar='FILE', help='arm geometry YAML (default: embedded arm)')
    r.add_argument('--tier', default=DEFAULT_TIER, choices=TIER_NAMES)
    return parser


def _design_parser(sub):
    from .. import design_study
    d = _command(sub, 'design', help='stiffness of a disk-resolved design, or a sweep (Dask)',
                 description=design_study.__doc__,
                 formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument('file', metavar='FILE', help='a design YAML, or a sweep YAML (base, sweep)')
    d.add_argument('--out', metavar='JSONL',
                   help='sweep: the results, one JSON line per design (resumed if it exists)')
    d.add_argument('--plot', metavar='PNG', help='sweep: the ratio against each parameter')
    d.add_argument('--scheduler', metavar='ADDRESS',
                   help='sweep: a running Dask scheduler (default: a local cluster)')
    d.add_argument('--workers', type=int, metavar='N',
                   help='sweep: local cluster worker processes (default: the CPU count)')
    d.add_argument('--serial', action='store_true', help='sweep: compute here, without Dask')


def _namespace_option(parser):
    parser.add_argument('--namespace', default='', metavar='NS',
                        help="the arm's ROS namespace (default: the root; bringup --namespace)")


def _ros_parsers(sub):
    def add(name, help_text):
        p = _command(sub, name, help=help_text)
        p.add_argument('--timeout', type=float, default=10.0, help='seconds (default 10)')
        p.add_argument('--geometry', metavar='FILE',
                       help='arm geometry YAML of the running stack (default: embedded arm)')
        _namespace_option(p)
        return p
    m = add('move', 'move to a configuration or tip target and wait (JSON result)')
    m.add_argument('--length', type=float, metavar='L')
    m.add_argument('--a', type=float, nargs=2, metavar=('AX', 'AY'))
    m.add_argument('--b', type=float, nargs=2, metavar=('BX', 'BY'))
    m.add_argument('--tip', type=float, nargs=3, metavar=('X', 'Y', 'Z'))
    m.add_argument('--direction', type=float, nargs=3, metavar=('DX', 'DY', 'DZ'))
    m.add_argument('--speed', type=float, default=1.0, help='speed scaling in (0, 1]')
    m.add_argument('--duration', type=float, default=0.0,
                   help='motion time [s]; 0: as fast as the scaled limits allow')
    m.add_argument('--tolerance-counts', type=float, default=3.0, metavar='N',
                   help='reached when every rack is within N encoder counts of its target '
                   '(default 3; the tip error is reported beside it)')
    _removed(m, '--tolerance', 'it was a tip tolerance in metres; use --tolerance-counts N, '
             'the rack tolerance in encoder counts (the tip error is reported beside it)')
    f = add('follow', 'follow a task-space trajectory from a YAML file')
    f.add_argument('file')
    for name in ('stop', 'home', 'state', 'enable', 'disable', 'recover'):
        add(name, '%s (JSON result)' % name)
    s = add('scene', 'simulator scenes')
    s.add_argument('action', choices=['load'])
    s.add_argument('file')
    b = _command(sub, 'bringup', help='start the nodes as child processes (Ctrl-C stops)')
    b.add_argument('--sim', action='store_true', help='with the simulator')
    b.add_argument('--scene', help='scene YAML for the simulator')
    b.add_argument('--can', action='store_true', help='with the CAN driver (can_driver)')
    b.add_argument('--emulate', action='store_true',
                   help='with --can: emulated CiA 402 drives as a device of their own (the '
                   'can_drives process, on a udp_multicast bus that stays on this host)')
    b.add_argument('--one-process', action='store_true',
                   help='with --sim: sim_node and the controller in one process (sim_arm; '
                   'the streams between them stay in the process)')
    b.add_argument('--record', metavar='DIR', help='record the run to the rosbag2 bag DIR')
    b.add_argument('--view', action='store_true',
                   help='serve the live 3D view for Foxglove on ws://127.0.0.1:8765')
    _namespace_option(b)
    rec = _command(sub, 'record', help='record topics to a rosbag2 bag (MCAP; Ctrl-C stops)')
    rec.add_argument('bag', metavar='DIR', help='bag folder to create')
    rec.add_argument('--topics', nargs='+', metavar='TOPIC', default=[],
                     help='topics to record (default: every topic in the namespace)')
    rec.add_argument('--split-seconds', type=float, default=30.0, metavar='S',
                     help='a new MCAP file every S seconds (default 30; >= 1)')
    rec.add_argument('--duration', type=float, default=0.0, metavar='S',
                     help='stop after S seconds (default: until Ctrl-C)')
    _namespace_option(rec)
    v = _command(sub, 'view', help='the arm live in Foxglove (WebSocket on 127.0.0.1; Ctrl-C '
                 'stops)')
    v.add_argument('--port', type=int, default=8765, help='0: any free port (default 8765)')
    v.add_argument('--rate', type=float, default=30.0, help='scene updates [Hz], 1 to 60')
    v.add_argument('--source', choices=['controller', 'sim_node'], default='controller',
                   help="whose arm state: the controller's estimate or the simulator's truth")
    _namespace_option(v)
    bag = _command(sub, 'bag', help='rosbag2 bags: info (JSON), repair a killed recording, '
                   'plot a run (PNG)')
    bag.add_argument('action', choices=['info', 'repair', 'plot'])
    bag.add_argument('bag', metavar='DIR')
    bag.add_argument('--out', metavar='PNG', help='plot: the image (default: DIR.png)')
    _namespace_option(bag)


def _ros_command(args, geometry):
    from . import ros_commands as rc
    problem = rc.check_arguments(args)
    if problem:
        print('dsbeam %s: %s' % (args.command, problem), file=sys.stderr)
        return 2
    args.arm = geometry
    commands = {'move': rc.move, 'follow': rc.follow, 'state': rc.state,
                'scene': rc.scene_load}
    for name in ('stop', 'home', 'enable', 'disable', 'recover'):
        commands[name] = rc.simple(name)
    return rc.run(commands[args.command], args)


def _checked_namespace(text):
    """('', the absolute namespace) or (why ``--namespace`` cannot be used, text)."""
    from ..node_tools import arm_namespace
    try:
        return '', arm_namespace(text)
    except ValueError as exc:
        return '--namespace: %s' % exc, text


def main(argv=None):
    """Entry point of the ``dsbeam`` console script.

    Ctrl-C ends any command with one line and exit status 130 (a command that started a motion
    stops it first, see ros_commands.run); a reader that goes away (``dsbeam state | head -c1``)
    ends it quietly.
    """
    try:
        return _main(argv)
    except BrokenPipeError:
        # Nobody reads any more: send the rest nowhere, so that closing stdout cannot fail too.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        print('dsbeam: interrupted (Ctrl-C)', file=sys.stderr)
        return 130


def _kin(args, geometry):
    """``dsbeam kin``: JSON lines on stdin, answers on stdout."""
    if args.list_tiers:
        for name, description in describe_tiers():
            print('%-12s %s' % (name, description))
        return 0
    if args.operation is None:
        print('dsbeam kin: give an operation (%s) or --list-tiers' % ', '.join(kin.OPERATIONS),
              file=sys.stderr)
        return 2
    if sys.stdin is None:
        print('dsbeam kin: standard input is closed: give one JSON object per line on it',
              file=sys.stderr)
        return 2
    if args.physics != 'continuous' and args.operation != 'statics':
        print('dsbeam kin: --physics is for the statics operation, not %s' % args.operation,
              file=sys.stderr)
        return 2
    kin.run(args.operation, sys.stdin, sys.stdout, geometry, make_tier(args.tier),
            args.physics)
    return 0


def _main(argv):
    args = _parser().parse_args(argv)
    try:
        path = getattr(args, 'geometry', None)
        geometry = ArmGeometry.load(path) if path else ArmGeometry.default()
    except KinematicsError as exc:
        print('dsbeam: %s' % exc, file=sys.stderr)
        return 2
    if args.command == 'kin':
        return _kin(args, geometry)
    if args.namespace is not None:          # every command that talks to a running stack
        problem, args.namespace = _checked_namespace(args.namespace)
        if problem:
            print('dsbeam %s: %s' % (args.command, problem), file=sys.stderr)
            return 2
    if args.command == 'bringup':
        from ..bringup import main as bringup
        return bringup(args)
    if args.command in ('move', 'follow', 'stop', 'home', 'state', 'enable', 'disable',
                        'recover', 'scene'):
        return _ros_command(args, geometry)
    if args.command in ('view', 'record', 'bag'):
        from . import bags
        return {'view': bags.view_command, 'record': bags.record_command,
                'bag': bags.bag_command}[args.command](args)
    if args.command == 'design':
        from ..design_study import design_command
        return design_command(args)
    if args.command == 'report':
        from ..report import kinematics_report
        print(kinematics_report(geometry, make_tier(args.tier)))
        return 0
    return 2


if __name__ == '__main__':
    sys.exit(main())
