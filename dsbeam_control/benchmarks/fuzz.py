#!/usr/bin/env python3
"""The suite's fuzz properties, longer: ``--examples N`` inputs per property (150 in the suite).

Run: ``ros2_ws/run python dsbeam_control/benchmarks/fuzz.py --examples 5000``. Prints the
inputs tried per class (examples times properties) and the pytest verdict; every input must be
answered or refused with a reason (the properties fail otherwise).
"""

import argparse
import os
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PROPERTIES = {
    'dsbeam kin, 5 operations x random JSON': (
        'dsbeam_control/test/test_hostile_inputs.py::test_every_kin_line_gets_one_answer', 5),
    'configuration_from_racks, hostile numbers': (
        'dsbeam_control/test/test_hostile_inputs.py::'
        'test_configuration_from_racks_answers_or_refuses', 1),
    'solve_ik, hostile targets': (
        'dsbeam_control/test/test_hostile_inputs.py::'
        'test_ik_answers_or_refuses_and_never_ignores_the_direction', 1),
    'YAML reader, random text': (
        'dsbeam_control/test/test_hostile_inputs.py::'
        'test_yaml_reader_answers_or_refuses_any_text', 1),
    'controller core, any timing': (
        'dsbeam_control/test/test_controller_core.py::test_any_timing_is_answered_never_raised',
        1),
}


def main(argv=None):
    """Run the properties with the chosen example count; exit with pytest's status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--examples', type=int, default=2000)
    args = parser.parse_args(argv)
    env = dict(os.environ, DSBEAM_FUZZ_EXAMPLES=str(args.examples))
    start = time.monotonic()
    proc = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-c',
                           os.path.join(REPO, 'ros2_ws', 'pytest.ini'), '--rootdir', REPO,
                           *[path for path, _ in PROPERTIES.values()]], cwd=REPO, env=env)
    elapsed = time.monotonic() - start
    print('\ninputs per class (%d examples per property, %.0f s):' % (args.examples, elapsed))
    for name, (_, count) in PROPERTIES.items():
        print('  %-45s %d' % (name, count * args.examples))
    return proc.returncode


if __name__ == '__main__':
    sys.exit(main())
