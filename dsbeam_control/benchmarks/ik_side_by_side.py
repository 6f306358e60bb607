#!/usr/bin/env python3
"""Inverse kinematics now against the solver of an earlier revision, side by side in one process.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/ik_side_by_side.py [--base 13361ff]``
(needs the repository's git history). The earlier ``kinematics/ik.py`` is read with
``git show BASE:...`` and loaded beside the current one (both on the current tiers); then, for
the kinematics benchmark's configuration set, alternately, the same targets with each: warm
starts (a seed perturbed around the solution, as the kinematics benchmark) and cold starts
(seeded from the straight arm at 0.2 m, what the controller passes when its arm is straight).
Prints medians, p99 and the converged counts, and writes ``results/ik_side_by_side.md``.
"""

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from dsbeam_control.kinematics import ArmGeometry, make_tier
from dsbeam_control.kinematics import ik as current
from dsbeam_control.kinematics.tiers import is_planar

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
IK_PATH = 'dsbeam_control/dsbeam_control/kinematics/ik.py'
sys.path.insert(0, HERE)
from kinematics_benchmark import configuration_set  # noqa: E402 - a sibling script


def load_base(revision):
    """The ik module of ``revision``, importable beside the current one."""
    source = subprocess.run(['git', 'show', '%s:%s' % (revision, IK_PATH)], cwd=HERE,
                            check=True, capture_output=True, text=True).stdout
    with tempfile.NamedTemporaryFile('w', suffix='.py', delete=False) as stream:
        stream.write(source)
    spec = importlib.util.spec_from_file_location('dsbeam_control.kinematics.ik_base',
                                                  stream.name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    os.unlink(stream.name)
    return module


def timed(module, geometry, tier, targets, seeds, repeats):
    """Median and p99 time [s] per solve and the converged count of ``module.solve_ik``."""
    times, converged = [], 0
    for (p, d), seed in zip(targets, seeds, strict=True):
        start = time.perf_counter()
        for _ in range(repeats):
            result = module.solve_ik(geometry, p, d, tier=tier, seed=seed, position_tol=1e-6,
                                     direction_tol=1e-6)
        times.append((time.perf_counter() - start) / repeats)
        converged += result.converged
    return float(np.median(times)), float(np.percentile(times, 99)), converged


def main(argv=None):
    """Run both solvers on the same targets and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--base', default='13361ff', help='the earlier revision')
    args = parser.parse_args(argv)
    base = load_base(args.base)
    geometry = ArmGeometry.default()
    xs = configuration_set(geometry, 300)
    lines = ['IK side by side: the solver of %s against the current one, alternately on the same '
             'targets, to 1e-6 m and 1e-6 rad' % args.base, '',
             '| tier | start | targets | %s median [ms] | current median [ms] | %s p99 [ms] '
             '| current p99 [ms] | %s converged | current converged |' % ((args.base,) * 3),
             '|---|---|---|---|---|---|---|---|---|']
    for name in ('planar', 'exact_3d'):
        tier = make_tier(name)
        current.start_table(geometry, tier)          # built before the timing
        chosen = [x for x in xs if is_planar(x) or name == 'exact_3d']
        targets = [(p, r[:, 2]) for p, r in (tier.tip_pose(geometry, x) for x in chosen)]
        rng = np.random.default_rng(11)
        warm = [x + rng.normal(scale=1e-3, size=5) * [0.01, 1, 1, 10, 10] for x in chosen]
        cases = (('warm', targets[::4][:40], warm[::4][:40], 5),
                 ('cold, straight-arm seed', targets, [[0.2, 0, 0, 0, 0]] * len(targets), 1))
        for label, tg, seeds, repeats in cases:
            old = timed(base, geometry, tier, tg, seeds, repeats)
            new = timed(current, geometry, tier, tg, seeds, repeats)
            lines.append('| %s | %s | %d | %.3g | %.3g | %.3g | %.3g | %d | %d |' % (
                name, label, len(tg), old[0] * 1e3, new[0] * 1e3, old[1] * 1e3, new[1] * 1e3,
                old[2], new[2]))
            print(lines[-1], file=sys.stderr)
    text = '\n'.join(lines) + '\n'
    print(text)
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, 'ik_side_by_side.md'), 'w') as stream:
        stream.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
