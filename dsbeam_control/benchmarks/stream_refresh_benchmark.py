#!/usr/bin/env python3
"""Rack streams along moves: full solves, Jacobian refreshes and CPU per update, refresh on/off.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/stream_refresh_benchmark.py``. Writes
``results/stream_refresh.md`` and ``.csv`` beside this script.

A rack stream (``kinematics/stream.py``) follows nearby rack sets by chord steps with the
Jacobian of its anchor; as the arm moves on, the steps contract more slowly until an update
runs out of them and takes a full solve. With ``refresh_ratio`` the stream takes the Jacobian
anew at a converged estimate instead. Measured side by side in one run, refresh on (the
default) and off, along cosine-profile moves between the CPU benchmark's two goals and three
more pairs, for the two streams of the nodes: the states at 50 Hz (``track``: rack sets up to
1 mm apart) and the drives' check of each command (converged to 1e-7 m, 8 nodes, rack sets up
to 0.2 mm apart, the rack speed limit at 250 Hz).
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np
from dsbeam_control.benchmarking import GOALS, write_results
from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
from dsbeam_control.kinematics.stream import (
    REFINE_STEPS,
    REFRESH_RATIO,
    TRACK_CONVERGE,
    TRACK_REANCHOR,
    TRACK_STEPS,
    RackStream,
)

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
MOVES = [tuple(GOALS), ([0.2, 5.0, -3.0, -10.0, 8.0], [0.28, -4.0, 4.0, 12.0, -10.0]),
         ([0.12, 0.0, 8.0, 0.0, -15.0], [0.32, 2.0, 0.0, 5.0, 0.0]),
         ([0.25, -8.0, -2.0, 20.0, 5.0], [0.18, 6.0, 6.0, -12.0, -12.0])]
# (name, largest rack move per update [m], propose's arguments, stream's arguments)
STREAMS = [('states at 50 Hz (track)', 1e-3, (TRACK_CONVERGE, TRACK_STEPS, True),
            {'nodes': 4, 'reanchor_step': TRACK_REANCHOR}),
           ("the drives' check of each command", 2e-4, (1e-7, REFINE_STEPS, False),
            {'nodes': 8, 'reanchor_step': 2e-3})]


def path(geometry, start, end, step):
    """Rack sets along a cosine-profile move from ``start`` to ``end`` (configurations)."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    travel = np.max(np.abs(rack_lengths_exact(geometry, end)
                           - rack_lengths_exact(geometry, start)))
    count = max(2, int(np.ceil(travel * np.pi / 2 / step)) + 1)   # the profile's peak speed
    s = (1 - np.cos(np.linspace(0, np.pi, count))) / 2
    return [rack_lengths_exact(geometry, start + t * (end - start)) for t in s]


def follow(geometry, racks, propose_args, stream_args, refresh_ratio):
    """(full solves, refreshes, CPU seconds) of one stream along ``racks``."""
    stream = RackStream(geometry, reanchor_every=10 ** 9, refresh_ratio=refresh_ratio,
                        **stream_args)
    start = time.process_time()
    for q in racks:
        if stream.propose(q, *propose_args) is None:
            stream.anchor(q)
        else:
            stream.accept()
    return stream.anchors, stream.refreshes, time.process_time() - start


def main(argv=None):
    """Run both streams with refresh on and off, three rounds alternating; print and save."""
    parser = argparse.ArgumentParser(allow_abbrev=False,
                                     description=__doc__.split('\n\n', 1)[0])
    parser.add_argument('--rounds', type=int, default=3, help='rounds, alternating')
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error('--rounds must be at least 1, got %d' % args.rounds)
    import platform
    geometry = ArmGeometry.default()
    rows, table = [], {}
    for name, step, propose_args, stream_args in STREAMS:
        paths = [path(geometry, a, b, step) for a, b in MOVES]
        paths += [list(reversed(p)) for p in paths]       # and back
        updates = sum(len(p) for p in paths)
        for k in range(args.rounds):
            for label, ratio in (('refresh', REFRESH_RATIO), ('no refresh', float('inf'))):
                solves = refreshes = cpu = 0
                for racks in paths:
                    a, r, c = follow(geometry, racks, propose_args, stream_args, ratio)
                    solves, refreshes, cpu = solves + a, refreshes + r, cpu + c
                rows.append({'stream': name, 'version': label, 'round': k + 1,
                             'updates': updates, 'full_solves': solves,
                             'refreshes': refreshes, 'cpu_per_update_s': cpu / updates})
                table.setdefault((name, label), []).append(rows[-1])
        print('%s: done' % name, flush=True)
    lines = ['Rack streams along moves (%s, Python %s, %s): %d moves there and back, full solves '
             'and Jacobian refreshes (the same in every round), CPU per update (median of %d '
             'rounds, alternating), refresh on and off side by side in one run.' % (
                 platform.machine(), platform.python_version(), time.strftime('%Y-%m-%d'),
                 len(MOVES), args.rounds), '',
             '| stream | updates | version | full solves | refreshes | CPU per update [us] |',
             '|---|---|---|---|---|---|']
    for (name, label), runs in table.items():
        lines.append('| %s | %d | %s | %d | %d | %.1f |' % (
            name, runs[0]['updates'], label, runs[0]['full_solves'], runs[0]['refreshes'],
            1e6 * statistics.median(r['cpu_per_update_s'] for r in runs)))
    text = '\n'.join(lines) + '\n'
    print(text)
    write_results(RESULTS, 'stream_refresh', text, rows)
    return 0


if __name__ == '__main__':
    sys.exit(main())
