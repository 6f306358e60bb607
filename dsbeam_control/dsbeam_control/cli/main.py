"""``dsbeam``: the command line of the stack (kinematics on JSON lines, reports)."""

import argparse
import sys

from ..kinematics import ArmGeometry, KinematicsError, describe_tiers, make_tier
from ..kinematics.tiers import DEFAULT_TIER, TIER_NAMES
from . import kin


def _parser():
    parser = argparse.ArgumentParser(prog='dsbeam', description=__doc__)
    sub = parser.add_subparsers(dest='command', required=True)
    k = sub.add_parser('kin', help='kinematics on JSON lines (stdin -> stdout)',
                       description=kin.__doc__, formatter_class=argparse.RawTextHelpFormatter)
    k.add_argument('operation', nargs='?', choices=kin.OPERATIONS)
    k.add_argument('--tier', default=DEFAULT_TIER, choices=TIER_NAMES,
                   help='model tier (default %(default)s)')
    k.add_argument('--geometry', metavar='FILE', help='arm geometry YAML (default: embedded arm)')
    k.add_argument('--list-tiers', action='store_true', help='list the tiers and exit')
    r = sub.add_parser('report', help='kinematics report of the arm (text)')
    r.add_argument('--geometry', metavar='FILE', help='arm geometry YAML (default: embedded arm)')
    r.add_argument('--tier', default=DEFAULT_TIER, choices=TIER_NAMES)
    return parser


def main(argv=None):
    """Entry point of the ``dsbeam`` console script."""
    args = _parser().parse_args(argv)
    try:
        geometry = ArmGeometry.load(args.geometry) if args.geometry else ArmGeometry.default()
    except KinematicsError as exc:
        print('dsbeam: %s' % exc, file=sys.stderr)
        return 2
    if args.command == 'kin':
        if args.list_tiers:
            for name, description in describe_tiers():
                print('%-12s %s' % (name, description))
            return 0
        if args.operation is None:
            print('dsbeam kin: give an operation (%s) or --list-tiers' % ', '.join(kin.OPERATIONS),
                  file=sys.stderr)
            return 2
        kin.run(args.operation, sys.stdin, sys.stdout, geometry, make_tier(args.tier))
        return 0
    if args.command == 'report':
        from ..report import kinematics_report
        print(kinematics_report(geometry, make_tier(args.tier)))
        return 0
    return 2


if __name__ == '__main__':
    sys.exit(main())
