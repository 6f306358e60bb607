"""``dsbeam record DIR``, ``dsbeam bag info | repair | plot DIR`` and ``dsbeam view``."""

import json
import math
import sys

from ..recording.bag import MIN_SPLIT_SECONDS, BagError


def record_command(args):
    """Record until Ctrl-C, SIGTERM or ``--duration``; the summary goes to stderr as JSON."""
    from ..recording.recorder import record
    if not (math.isfinite(args.split_seconds) and MIN_SPLIT_SECONDS <= args.split_seconds <= 3600):
        print('dsbeam record: --split-seconds must be in [%g, 3600], got %r' % (
            MIN_SPLIT_SECONDS, args.split_seconds), file=sys.stderr)
        return 2
    if not (math.isfinite(args.duration) and 0 <= args.duration <= 1e7):
        print('dsbeam record: --duration must be in [0, 1e7] s, got %r' % args.duration,
              file=sys.stderr)
        return 2
    return _until_stopped(lambda: record(
        ['dsbeam', '--ros-args', '-r', '__ns:=' + args.namespace], bag_path=args.bag,
        topics=args.topics, split_seconds=args.split_seconds, duration=args.duration))


def _until_stopped(run):
    """Run a node until it stops: 0, or 1 with its one-line reason when it could not start."""
    try:
        run()
    except SystemExit as exc:
        if exc.code not in (None, 0):
            print(exc.code, file=sys.stderr)
            return 1
    return 0


def view_command(args):
    """Serve the live view until Ctrl-C or SIGTERM."""
    from ..node_tools import run_node
    from ..view.node import ViewNode
    if not (0 <= args.port <= 65535):
        print('dsbeam view: --port must be in [0, 65535], got %r' % args.port, file=sys.stderr)
        return 2
    if not (math.isfinite(args.rate) and 1 <= args.rate <= 60):
        print('dsbeam view: --rate must be in [1, 60] Hz, got %r' % args.rate, file=sys.stderr)
        return 2
    return _until_stopped(lambda: run_node(ViewNode, args=[
        'dsbeam', '--ros-args', '-r', '__ns:=' + args.namespace, '-p', 'port:=%d' % args.port,
        '-p', 'rate:=%r' % args.rate, '-p', 'source:=' + args.source]))


def bag_command(args):
    """Print the bag's info, repair it, or plot it; the outcome as JSON."""
    from ..recording.info import bag_info
    from ..recording.plot import plot_run
    from ..recording.repair import repair
    actions = {'info': lambda: bag_info(args.bag), 'repair': lambda: repair(args.bag),
               'plot': lambda: plot_run(args.bag, args.out or args.bag.rstrip('/') + '.png',
                                        args.namespace)}
    try:
        out = actions[args.action]()
    except (BagError, OSError) as exc:
        print(json.dumps({'success': False, 'message': str(exc)}))
        return 1
    print(json.dumps({'success': True, **out}))
    return 0
