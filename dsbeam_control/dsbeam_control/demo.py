"""The main job on the embedded default arm (grows with the simulator and controller issues).

Today it prints the kinematics report of the default arm from the model library.
"""

import argparse
import sys

from .kinematics import ArmGeometry, make_tier
from .kinematics.tiers import DEFAULT_TIER, TIER_NAMES
from .report import kinematics_report


def main(argv=None):
    """Run the demo; return the process exit code."""
    parser = argparse.ArgumentParser(prog='ros2_ws/run demo', description=__doc__)
    parser.add_argument('--tier', default=DEFAULT_TIER, choices=TIER_NAMES)
    parser.add_argument('--geometry', metavar='FILE')
    args = parser.parse_args(argv)
    geometry = ArmGeometry.load(args.geometry) if args.geometry else ArmGeometry.default()
    print(kinematics_report(geometry, make_tier(args.tier)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
