"""``dsbeam bringup --sim | --can [--emulate]``: start the stack's nodes as child processes.

There is no ros2 launch here.

The children run with the caller's environment (loopback discovery, ROS_DOMAIN_ID), get the
shared parameter files and ``--namespace`` (``-r __ns:=``), and are stopped by their own process
ids: SIGINT first, then SIGKILL after a grace period. SIGINT and SIGTERM to bringup are
forwarded to them.

A child that dies is reported (name, exit status) and the others keep running: the controller
holds without feedback and the drives hold without commands, which is the safe state; taking
the rest down with it would only remove the diagnostics. bringup ends when every child has
ended, or on SIGINT / SIGTERM.
"""

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import zlib

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_prefix

from .can.drives import DEFAULT_GROUP


def drives_port(namespace):
    """The UDP port of one stack's emulated CAN bus: apart per ROS domain and namespace."""
    domain = int(os.environ.get('ROS_DOMAIN_ID', '0') or 0)
    return 20000 + (domain * 257 + zlib.crc32(namespace.encode())) % 40000


def executable(package, name):
    """Path of an installed node executable (where ``ros2 run`` looks)."""
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise SystemExit('bringup: package %s is not installed (ros2_ws/run setup)' % package
                         ) from None
    path = os.path.join(prefix, 'lib', package, name)
    if not os.access(path, os.X_OK):
        raise SystemExit('bringup: no executable %s in %s' % (name, package))
    return path


def share(package, *parts):
    """A file under the package's share directory."""
    return os.path.join(get_package_prefix(package), 'share', package, *parts)


class Stack:
    """The child processes of one bringup.

    ``params`` go to the controller, ``driver_params`` to the driver (sim_node or can_driver),
    each as ``name:=value``. Every node starts in ``namespace`` (absolute, ``/`` for the root):
    its relative names move with it, so two stacks in one domain stay apart. ``record``: a bag
    folder the recorder (started first, so it sees every node come up) writes the run to;
    ``view``: the live view for Foxglove (``viewer``), on its default port when True, else on
    the port given. ``emulate`` with ``can``: True starts the emulated drives as a device of
    their own (``can_drives``, a process beside can_driver on a udp_multicast bus of this
    stack's own port); ``'in_process'`` runs them inside can_driver on the virtual bus (its
    ``inject_fault`` service needs them there). ``one_process`` with ``sim``: sim_node and the
    controller in one process (``sim_arm``): the same nodes, names and parameters, the streams
    between them delivered inside the process.
    """

    def __init__(self, sim=True, scene=None, params=(), quiet=False, can=False, emulate=False,
                 driver_params=(), namespace='/', record=None, view=None, controller=True,
                 one_process=False):
        if one_process and not (sim and controller):
            raise ValueError('one_process runs sim_node and the controller together: it needs '
                             'sim and controller')
        self.children = []
        self.names = []
        self.reported = set()
        self._out = subprocess.DEVNULL if quiet else None
        self._namespace = namespace
        self._overrides = None      # the parameter file of a one-process arm's own values
        if record:
            # JSON text is a YAML string: a folder named "true" or "12" stays a string.
            self._start('dsbeam_control', 'recorder',
                        ['bag_path:=' + json.dumps(os.path.abspath(record))], params_file=False)
        if sim:
            extra = ['scene_file:=%s' % os.path.abspath(scene)] if scene else []
            if one_process:
                self._start_arm(extra + list(driver_params), list(params))
            else:
                self._start('dsbeam_sim_node', 'sim_node', extra + list(driver_params))
        if can:
            extra = []
            if emulate == 'in_process':
                extra = ['emulate:=true']
            elif emulate:
                port = drives_port(namespace)
                bus = ['interface:=udp_multicast', 'channel:=%s' % DEFAULT_GROUP,
                       'udp_port:=%d' % port]
                # The drives stand for devices of their own: SCHED_FIFO, so this host's other
                # work does not make them late (where the system refuses it, they say so).
                self._start('dsbeam_control', 'can_drives', [
                    '--channel', DEFAULT_GROUP, '--port', str(port), '--priority', '30',
                    '--params-file',
                    share('dsbeam_control', 'config', 'can_driver.yaml')] + [
                    a for p in driver_params for a in ('-p', p)], ros=False)
                extra = bus
            self._start('dsbeam_control', 'can_driver', extra + list(driver_params))
        if controller and not one_process:  # False: the benchmarks' ceiling, a bare publisher
            self._start('dsbeam_control', 'controller', list(params))
        if view is not None and view is not False:
            port = [] if view is True else ['port:=%d' % view]
            self._start('dsbeam_control', 'viewer', port, params_file=False)

    def _start(self, package, name, params, params_file=True, ros=True):
        if not ros:          # a plain executable (the emulated drives): its own arguments
            argv = [executable(package, name)] + list(params)
            self.children.append(subprocess.Popen(argv, stdout=self._out, stderr=self._out,
                                                  start_new_session=True))
            self.names.append(name)
            return
        argv = [executable(package, name), '--ros-args', '-r', '__ns:=' + self._namespace]
        if params_file:
            argv += ['--params-file', share(package, 'config', name + '.yaml')]
        for p in params:
            argv += ['-p', p]
        self.children.append(subprocess.Popen(argv, stdout=self._out, stderr=self._out,
                                              start_new_session=True))
        self.names.append(name)

    def _start_arm(self, driver_params, params):
        """sim_node and the controller in one process: both parameter files, then their own.

        A ``-p`` would set a name for every node of the process (both have ``rate``), so each
        node's own values go into a parameter file of sections by node name.
        """
        files = [share('dsbeam_sim_node', 'config', 'sim_node.yaml'),
                 share('dsbeam_control', 'config', 'controller.yaml')]
        if driver_params or params:
            sections = {}
            for node, values in (('sim_node', driver_params), ('controller', params)):
                sections['/**/' + node] = {'ros__parameters': dict(
                    parameter_item(p) for p in values)}
            with tempfile.NamedTemporaryFile('w', suffix='.yaml', prefix='sim_arm_',
                                             delete=False) as stream:
                yaml.safe_dump(sections, stream)
            self._overrides = stream.name
            files.append(stream.name)
        argv = [executable('dsbeam_sim_node', 'sim_arm'), '--ros-args', '-r',
                '__ns:=' + self._namespace]
        for path in files:
            argv += ['--params-file', path]
        self.children.append(subprocess.Popen(argv, stdout=self._out, stderr=self._out,
                                              start_new_session=True))
        self.names.append('sim_arm')

    def alive(self):
        """Whether every child still runs."""
        return all(c.poll() is None for c in self.children)

    def any_alive(self):
        """Whether at least one child still runs."""
        return any(c.poll() is None for c in self.children)

    def newly_ended(self):
        """(name, exit status) of the children that ended since the last call."""
        out = []
        for name, child in zip(self.names, self.children, strict=True):
            if child.poll() is not None and child.pid not in self.reported:
                self.reported.add(child.pid)
                out.append((name, child.returncode))
        return out

    def stop(self, grace=5.0):
        """Stop every child by its id: SIGINT, then SIGKILL after ``grace`` seconds.

        The recorder goes last, so that the bag holds the other nodes' last messages.
        """
        named = list(zip(self.names, self.children, strict=True))
        self._stop([c for n, c in named if n != 'recorder'], grace)
        self._stop([c for n, c in named if n == 'recorder'], grace)
        if self._overrides is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._overrides)
            self._overrides = None

    @staticmethod
    def _stop(children, grace):
        for child in children:
            if child.poll() is None:
                os.killpg(child.pid, signal.SIGINT)
        deadline = time.monotonic() + grace
        for child in children:
            try:
                child.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)
                child.wait(timeout=grace)


def parameter_item(text):
    """(name, value) of a ``name:=value`` parameter (the value read as YAML, as ``-p`` does)."""
    name, sep, value = text.partition(':=')
    if not sep or not name:
        raise ValueError('a parameter is name:=value, got %r' % (text,))
    return name, yaml.safe_load(value)


def main(args):
    """Run the stack until interrupted; return the exit code."""
    if args.sim == args.can:
        print('bringup: give exactly one of --sim (simulator) and --can (CAN driver)',
              file=sys.stderr)
        return 2
    if args.emulate and not args.can:
        print('bringup: --emulate goes with --can', file=sys.stderr)
        return 2
    if args.scene and not args.sim:
        print('bringup: --scene goes with --sim', file=sys.stderr)
        return 2
    if args.one_process and not args.sim:
        print('bringup: --one-process goes with --sim (sim_node and the controller in one '
              'process)', file=sys.stderr)
        return 2
    events = []

    def note(signum, frame):
        events.append(signum)
    # A signal to bringup ends the wait; a child that exits is reported and the rest run on.
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGCHLD, signal.SIGALRM):
        signal.signal(signum, note)

    def stop_requested():
        return any(e in (signal.SIGINT, signal.SIGTERM) for e in events)
    stack = Stack(sim=args.sim, scene=args.scene, can=args.can, emulate=args.emulate,
                  namespace=args.namespace, record=args.record, view=args.view or None,
                  one_process=args.one_process)
    try:
        while stack.any_alive() and not stop_requested():
            for name, status in stack.newly_ended():
                print('bringup: %s ended (exit status %s); the other nodes keep running and '
                      'hold (Ctrl-C stops them)' % (name, status), file=sys.stderr, flush=True)
            events[:] = [e for e in events if e in (signal.SIGINT, signal.SIGTERM)]
            signal.setitimer(signal.ITIMER_REAL, 1.0)   # a pause that always ends
            signal.pause()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        stack.stop()
    return 0 if stop_requested() else 1
