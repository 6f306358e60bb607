"""The soak in one minute (the 30-minute run is dsbeam_control/benchmarks/soak.py)."""

import json
import math
import os
import subprocess
import sys

import pytest
from ros_helpers import HERE
from test_controller import LOADED_MACHINE, LOADED_WATCHDOG

SOAK = os.path.join(os.path.dirname(HERE), 'dsbeam_control', 'benchmarks', 'soak.py')


@pytest.mark.ros
@pytest.mark.slow
def test_one_minute_soak_keeps_every_node_up_and_flat(tmp_path):
    # The test stacks' settings (tests/test_controller.py): a starved simulator on a loaded
    # machine must not turn this into a test of the tracking abort or the watchdog.
    proc = subprocess.run([sys.executable, SOAK, '--minutes', '1', '--out', str(tmp_path),
                           *[a for p in LOADED_MACHINE for a in ('--controller-param', p)],
                           '--driver-param', LOADED_WATCHDOG],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(tmp_path / 'soak.json') as stream:
        summary = json.load(stream)
    assert summary['alive'] and summary['no_answer'] == 0
    assert summary['controller_callback_errors'] == 0
    assert summary['sent'] >= 7 and summary['refused'] == 0, summary['refusal_reasons']
    # Goals followed to their end are reached at the racks (3 counts); on a loaded machine a
    # starved simulator can lag the stream past a drive guard and end one early, held.
    followed = summary['reached'] + summary['not_reached']
    assert followed >= 3 and summary['reached'] >= 0.8 * followed, summary
    # The task strategy sends consistent rack sets; holding where the racks were measured
    # (at start-up) carries their quantisation, at most half an encoder count per rack, so a
    # residual (a unit direction's projection) of at most sqrt(6) / 2 counts. No drift.
    step = 2 * math.pi * 0.005 / 4096
    assert summary['max_consistency_residual_m'] <= math.sqrt(6) / 2 * step, summary
    # No leak: growth over a minute is allocator noise (the 30-minute soak: under 1 MiB), not
    # per-cycle allocation (the 30 000 cycles of each node at 500 Hz would leave 8 MiB at
    # 280 bytes a cycle).
    for name, start in summary['rss_start_mib'].items():
        assert summary['rss_end_mib'][name] - start < 8.0, (name, summary)
