"""Helpers shared by the stack's nodes: parameters, guarded callbacks and the Jazzy main pattern."""

import contextlib
import functools
import gc
import inspect
import signal
import threading

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import (
    InvalidNamespaceException,
    InvalidParameterTypeException,
    InvalidParameterValueException,
    InvalidServiceNameException,
    InvalidTopicNameException,
    ParameterException,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_full_topic_name import validate_full_topic_name
from rclpy.validate_namespace import validate_namespace

from .drive.commands import MAX_INCONSISTENCY
from .drive.sources import TWO_COMMAND_SOURCES
from .drive.state import MAX_COMMAND_JUMP, RESUME_TOLERANCE
from .error_codes import ErrorCode
from .parameter_service import CheckedParameterService
from .parameters import Param, declare_table

# History depth of the high-rate streams (joint_states, rack_command). A reliable KEEP_LAST
# writer drops a sample its history overwrites before every reader acknowledged it: 100 covers
# 0.1 s of late acknowledgements at 1 kHz (a recorder on a loaded machine) for 100 samples of
# memory.
STREAM_DEPTH = 100

# Request and response history of every service of the stack. rclpy's default (KEEP_LAST 10)
# overwrites the oldest requests of a burst the executor has not taken yet, and the oldest
# responses a client has not acknowledged yet: those requests are never answered. A burst of up
# to this many requests at once is answered in full (tests/test_peers.py sends 200 in a second
# on a loaded machine); a request is small, so the history costs little.
SERVICE_DEPTH = 1000
SERVICE_QOS = QoSProfile(depth=SERVICE_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)


def float_range(low, high, description, read_only=False):
    """A ParameterDescriptor for a float in [low, high]."""
    return ParameterDescriptor(description=description, read_only=read_only,
                               floating_point_range=[FloatingPointRange(from_value=low,
                                                                        to_value=high)])


class StartupError(SystemExit):
    """A start-up value the node cannot run with: one line naming it and what is allowed."""


SIM_TIME_REASON = ('the dsbeam stack runs on the steady clock (its timers, supervision and '
                   'trajectories); simulated time (/clock) is not supported')


def _refuse_sim_time(parameters):
    for p in parameters:
        if p.name == 'use_sim_time' and p.value is not False:
            return SetParametersResult(successful=False, reason='use_sim_time %r refused: %s'
                                       % (p.value, SIM_TIME_REASON))
    return SetParametersResult(successful=True)


class GuardedNode(Node):
    """A Node whose callbacks never end the process, and whose parameters fail in one line.

    - Every service, subscription and timer callback runs inside a guard: an exception is logged
      (throttled) and counted in ``callback_errors``; a service then answers ``success=False``,
      ``error_code=INTERNAL`` with the reason, and the node keeps its last good state.
    - ``declare_parameter`` accepts an integer for a double parameter (``rate:=500``) and turns
      a refused start-up value into :class:`StartupError` (one line, exit status 1).
    - :meth:`serialize_callbacks` makes every guarded callback hold a lock while it runs (a
      coroutine only between its awaits), for a node that also works on a thread of its own.
    - Its parameter services answer one result with a reason per parameter
      (``parameter_service.py``), and every service keeps SERVICE_DEPTH requests.
    """

    def __init__(self, name, start_parameter_services=True, **kwargs):
        super().__init__(name, start_parameter_services=False, **kwargs)
        self.callback_errors = 0
        self._callback_lock = None
        if start_parameter_services:
            # rclpy's own leaves a reply without results for a bad type id (parameter_service).
            self._parameter_service = CheckedParameterService(self)
        # The stack runs on the steady clock (timers, supervision, trajectories): with
        # use_sim_time and no /clock every node would freeze, so it is refused, not half-honoured.
        if self.get_parameter('use_sim_time').value is True:
            raise StartupError('%s: use_sim_time true refused: %s' % (self.get_name(),
                                                                     SIM_TIME_REASON))
        self.add_on_set_parameters_callback(_refuse_sim_time)

    # ------------------------------------------------------------------------ serialization
    def serialize_callbacks(self, lock):
        """Hold ``lock`` (a threading.RLock) in every guarded callback from now on.

        A coroutine callback holds it only while it runs, never across an await: a callback
        waiting for a solver must not hold off the thread that shares the lock.
        """
        self._callback_lock = lock

    def callback_section(self):
        """The lock of :meth:`serialize_callbacks` as a context (none: a null context)."""
        lock = self._callback_lock
        return lock if lock is not None else contextlib.nullcontext()

    def serialized(self, callback):
        """``callback`` (a function or a coroutine function) holding the callback lock."""
        if inspect.iscoroutinefunction(callback):
            @functools.wraps(callback)
            async def locked_async(*args):
                lock = self._callback_lock
                if lock is None:
                    return await callback(*args)
                return await LockedSteps(callback(*args), lock)
            return locked_async

        @functools.wraps(callback)
        def locked(*args):
            with self.callback_section():
                return callback(*args)
        return locked

    # ------------------------------------------------------------------------------ parameters
    def declare_parameter(self, name, value=None, descriptor=None, ignore_override=False):
        """Declare like rclpy, with the two start-up rules of the class docstring."""
        override = self._parameter_overrides.get(name)
        if (isinstance(value, float) and override is not None
                and override.type_ == Parameter.Type.INTEGER):
            # ROS 2 reads "500" as an integer; for a double parameter it means 500.0.
            self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                        float(override.value))
        try:
            return super().declare_parameter(name, value, descriptor, ignore_override)
        except InvalidParameterTypeException:
            got = self._parameter_overrides[name].value
            raise StartupError('%s: parameter %s = %r has the wrong type; expected %s like %r'
                               % (self.get_name(), name, got,
                                  _type_name(Parameter.Type.from_parameter_value(value)),
                                  value)) from None
        except InvalidParameterValueException as exc:
            got = self._parameter_overrides.get(name)
            shown = got.value if got is not None else value
            reason = str(exc).split('Reason: ', 1)[-1]
            raise StartupError('%s: parameter %s = %r refused: %s' % (
                self.get_name(), name, shown, reason)) from None
        except ParameterException as exc:
            raise StartupError('%s: parameter %s: %s' % (self.get_name(), name, exc)) from None

    # ------------------------------------------------------------------------------- callbacks
    def create_service(self, srv_type, srv_name, callback, qos_profile=SERVICE_QOS, **kwargs):
        """Create a service whose callback answers INTERNAL instead of raising (SERVICE_QOS)."""
        return super().create_service(srv_type, srv_name,
                                      self._guard(self.serialized(callback),
                                                  'service ' + srv_name, True),
                                      qos_profile=qos_profile, **kwargs)

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        """Create a subscription whose callback drops a message instead of raising."""
        return super().create_subscription(msg_type, topic,
                                           self._guard(self.serialized(callback),
                                                       'topic ' + topic),
                                           qos_profile, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, serialize=True, **kwargs):
        """Create a timer whose callback logs instead of raising.

        ``serialize=False``: the callback does not hold the callback lock (it takes it itself
        where it must, for a part of its work).
        """
        name = getattr(callback, '__name__', 'timer')
        return super().create_timer(timer_period_sec,
                                    self._guard(self.serialized(callback) if serialize
                                                else callback, name), *args, **kwargs)

    def on_callback_error(self, what, exc):
        """Bring the node to its safe state after a failed callback; say what that is.

        Override where a failure can leave something half done (the controller brakes).
        """
        return 'the node keeps its last good state'

    def report_callback_error(self, what, exc):
        """Count and log a failed callback, bring the node to its safe state; return that."""
        with self.callback_section():
            self.callback_errors += 1
            safe = self.on_callback_error(what, exc)
        self.get_logger().error('%s: %s: %s (%s; %d so far)'
                                % (what, type(exc).__name__, exc, safe, self.callback_errors),
                                throttle_duration_sec=1.0)
        return safe

    def _guard(self, callback, what, service=False):
        def fail(exc, args):
            safe = self.report_callback_error(what, exc)
            if not service:
                return None
            response = args[1]
            for field, val in (('success', False), ('error_code', ErrorCode.INTERNAL),
                               ('message', 'internal error (%s: %s); %s'
                                % (type(exc).__name__, exc, safe))):
                if hasattr(response, field):
                    setattr(response, field, val)
            return response

        if inspect.iscoroutinefunction(callback):
            @functools.wraps(callback)
            async def guarded_async(*args):
                try:
                    return await callback(*args)
                except (KeyboardInterrupt, SystemExit, ExternalShutdownException):
                    raise
                except Exception as exc:  # noqa: BLE001 - the node's boundary
                    return fail(exc, args)
            return guarded_async

        @functools.wraps(callback)
        def guarded(*args):
            try:
                return callback(*args)
            except (KeyboardInterrupt, SystemExit, ExternalShutdownException):
                raise
            except Exception as exc:  # noqa: BLE001 - the node's boundary: report, keep state
                return fail(exc, args)
        return guarded


class LockedSteps:
    """Await ``coroutine``, holding ``lock`` only while it runs: not across its awaits."""

    def __init__(self, coroutine, lock):
        self._coroutine = coroutine
        self._lock = lock

    def __await__(self):
        coroutine, value, error = self._coroutine, None, None
        while True:
            with self._lock:
                try:
                    waiting = (coroutine.send(value) if error is None
                               else coroutine.throw(error))
                except StopIteration as done:
                    return done.value
            value, error = None, None
            try:
                value = yield waiting
            except GeneratorExit:
                coroutine.close()
                raise
            except BaseException as exc:  # noqa: BLE001 - thrown into the task: passed on
                error = exc


# The drives' jump guards and consistency bound, parameters of sim_node and can_driver alike
# (drive/state.py and drive/commands.py say why): name, default [m], range, description.
DRIVE_GUARDS = (
    Param('resume_tolerance', RESUME_TOLERANCE,
          'a holding drive resumes only on a command this close to its racks [m]', 1e-6, 0.1),
    Param('max_command_jump', MAX_COMMAND_JUMP,
          'refuse a command further than this from the racks [m]', 1e-4, 0.5),
    Param('max_inconsistency', MAX_INCONSISTENCY,
          'refuse a rack set further than this from every consistent one [m]', 1e-7, 0.05),
)


def declare_drive_guards(node):
    """Declare DRIVE_GUARDS on ``node`` (read-only); return their values in that order."""
    values = declare_table(node, DRIVE_GUARDS)
    return tuple(values[row.name] for row in DRIVE_GUARDS)


def command_sources_warning(node, topic, live=False):
    """'' or a warning for the drive status when more than one node publishes ``topic``.

    Two controllers (or a controller and a test tool) streaming at once fight over the racks;
    the drives cannot tell whose command is right, so they say so on every status, and while
    both are ``live`` (their commands interleave: drive/sources.py) they follow neither.
    ``topic`` is the name the node subscribed with: relative names are expanded and remapped
    as for it.
    """
    name = node.resolve_topic_name(topic)
    if live:
        return ' [refusing: %s]' % TWO_COMMAND_SOURCES
    count = node.count_publishers(name)
    if count <= 1:
        return ''
    return ' [warning: %d publishers on %s: more than one command source]' % (count, name)


def _type_name(kind):
    return {Parameter.Type.DOUBLE: 'a double', Parameter.Type.INTEGER: 'an integer',
            Parameter.Type.STRING: 'a string', Parameter.Type.BOOL: 'a bool'}.get(
                kind, kind.name.lower() if hasattr(kind, 'name') else str(kind))


# The longest relative names any node of the stack forms (action and parameter services), and
# the longest full name ROS allows (rcl: 255 - 8 for the middleware's prefix and suffix).
LONGEST_NAMES = ('controller/follow_trajectory/_action/cancel_goal',
                 'can_driver_services/describe_parameters',
                 'can_driver_services/get_parameter_types')
MAX_FULL_NAME = 247


def arm_namespace(text):
    """The absolute ROS namespace of one arm from a user's ``--namespace`` value.

    ``''`` is the root ``/``; ``left`` and ``/left`` are ``/left``; ``a/b`` nests. Raises
    ``ValueError`` naming the value and the rule it breaks (ROS names: letters, digits and
    underscores in tokens separated by ``/``, no token starting with a digit, no trailing ``/``).
    """
    if not isinstance(text, str):
        raise ValueError('a namespace is text, got %r' % (text,))
    namespace = text if text.startswith('/') else '/' + text
    try:
        validate_namespace(namespace)
    except InvalidNamespaceException as exc:
        raise ValueError('namespace %r is not a ROS namespace: %s' % (
            text, str(exc).splitlines()[0].rstrip(':'))) from None
    # The names the nodes form under it must be valid too (a full name has at most 247
    # characters), not only the prefix: check the longest ones.
    for name in LONGEST_NAMES:
        full = namespace.rstrip('/') + '/' + name
        try:
            validate_full_topic_name(full, is_service=True)
        except (InvalidServiceNameException, InvalidTopicNameException):
            room = MAX_FULL_NAME - len(name) - 1
            raise ValueError('namespace of %d characters is too long: the stack forms names '
                             'like %s/%s; a namespace may have at most %d characters' % (
                                 len(namespace), namespace[:20] + '...', name, room)) from None
    return namespace


def _spin_quietly(executor):
    try:
        executor.spin()
    except ExternalShutdownException:
        pass   # the main thread shuts the context down: this thread just ends


def _spin_on_thread(node, name):
    """(node, its executor, the daemon thread spinning it), started."""
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    thread = threading.Thread(target=_spin_quietly, args=(executor,), name=name, daemon=True)
    thread.start()
    return node, executor, thread


def run_node(factory, args=None, companion=None, until=None, on_stop=None, others=()):
    """rclpy.init, spin ``factory()`` until SIGINT/SIGTERM or shutdown, destroy it, try_shutdown.

    SIGINT and SIGTERM only set a flag, read between executor turns (every 0.1 s at most):
    rclpy's own handling raises KeyboardInterrupt wherever the main thread is, and inside the
    message conversion of a take that surfaces as a RuntimeError traceback.

    ``companion(node)``, if given, builds a second node spun by its own executor on a daemon
    thread (services that wait for the main node's timer). ``until(node)``, if given, ends the
    run as a signal would once it returns true (checked between executor turns).
    ``on_stop(node, executor)``, if given, runs once the run ends, before the node is destroyed
    (the recorder drains what is still queued). ``others``: factories (no argument) of more
    nodes for this process, each spun by its own executor on a daemon thread as the companion
    (composition: messages between nodes of one process are delivered in the process, without
    the middleware's transport); they are destroyed first, in reverse order.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def request_stop(signum, frame):
        stop.set()
    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    spun = []          # (node, executor, thread) of the companion and the others
    try:
        node = factory()
        if companion is not None:
            spun.append(_spin_on_thread(companion(node), 'companion'))
        for make in others:
            spun.append(_spin_on_thread(make(), 'spin_' + make.__name__))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # Everything built so far (modules, the node, its entities) lives as long as the
        # process: out of the cyclic collector with it. A full collection over those ~70k
        # objects took 11 to 20 ms here, a stall of any fixed-rate loop; what is allocated from
        # now on is still collected.
        gc.freeze()
        while not stop.is_set() and not (until is not None and until(node)):
            executor.spin_once(timeout_sec=0.1)
        if on_stop is not None:
            on_stop(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Each side spin ends before its node goes: a thread still waiting inside rclpy at
        # exit aborts the process ("terminate called without an active exception").
        for side, side_executor, side_thread in reversed(spun):
            side_executor.shutdown(timeout_sec=2.0)
            side_thread.join(timeout=2.0)
            side.destroy_node()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
        # The frozen objects go back to the collector: the nodes' reference cycles are freed
        # before the interpreter exits (nanobind otherwise reports Ruckig's objects leaked).
        spun = node = None
        gc.unfreeze()
        gc.collect()
