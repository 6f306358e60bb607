"""Reading files and YAML from users without trusting them (no ROS inside).

Every input is bounded before it is parsed: a regular file only (not a directory, a FIFO or
``/dev/zero``), at most ``max_bytes``, UTF-8; YAML through the safe loader only (no tags that
build objects; 1e-3 is a number, as in YAML 1.2), at most ``MAX_DEPTH`` levels and
``MAX_NODES`` values (aliases count each time they are used, so a "billion laughs" document
is refused, not expanded), string keys only.
Numbers are finite floats within float range (a 400-digit integer is refused, not an
OverflowError later). Every refusal is an :class:`InputError` that names the source and why.
"""

import math
import os
import re
import stat

import yaml

MAX_DEPTH = 32
# Flow brackets nested deeper than this are refused before parsing. Four times MAX_DEPTH: the
# count does not skip brackets inside quoted text, so it only bounds the true depth.
FLOW_DEPTH_GUARD = 4 * MAX_DEPTH
MAX_NODES = 200_000
MAX_FILE_BYTES = 1 << 20   # 1 MiB: a scene or trajectory file is a few kB


class _Loader(yaml.SafeLoader):
    """The safe loader, reading 1e-3 and 1e300 as numbers (YAML 1.2) rather than as text."""


_Loader.add_implicit_resolver(
    'tag:yaml.org,2002:float', re.compile(r'^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$'),
    list('-+0123456789'))


class InputError(ValueError):
    """A file or document that cannot be used; the message says where and why."""


def read_text(path, what='file', max_bytes=MAX_FILE_BYTES):
    """Return the UTF-8 text of the regular file ``path``, at most ``max_bytes`` long."""
    if not isinstance(path, str) or not path or '\0' in path:
        raise InputError('%s path must be a non-empty string, got %r' % (what, path))
    try:
        # The type is checked before the file is opened (opening a FIFO waits for a writer),
        # and the open itself never waits (O_NONBLOCK), should the path change in between.
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise InputError('cannot read %s %s: not a regular file' % (what, path))
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0))
        with open(fd, 'rb') as stream:
            info = os.fstat(stream.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise InputError('cannot read %s %s: not a regular file' % (what, path))
            if info.st_size > max_bytes:
                raise InputError('cannot read %s %s: %d bytes, at most %d allowed'
                                 % (what, path, info.st_size, max_bytes))
            data = stream.read(max_bytes + 1)
    except OSError as exc:
        raise InputError('cannot read %s %s: %s' % (what, path, exc.strerror or exc)) from None
    if len(data) > max_bytes:
        raise InputError('cannot read %s %s: more than %d bytes' % (what, path, max_bytes))
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise InputError('cannot read %s %s: not UTF-8 text (byte %d)'
                         % (what, path, exc.start)) from None


def load_yaml(text, source='document', max_bytes=MAX_FILE_BYTES):
    """Parse YAML ``text`` with the safe loader and the bounds of the module docstring."""
    if not isinstance(text, str):
        raise InputError('%s must be text, got %s' % (source, type(text).__name__))
    if len(text) > max_bytes:
        raise InputError('%s: %d characters, at most %d allowed' % (source, len(text), max_bytes))
    if _bracket_depth(text) > FLOW_DEPTH_GUARD:
        # Refused before the parser recurses into it: PyYAML takes seconds to reach its
        # recursion limit on "[[[[..." (a service thread stalled that long by one request).
        raise InputError('%s: nested too deeply (at most %d levels)' % (source, MAX_DEPTH))
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = 'line %d' % (mark.line + 1) if mark else 'somewhere'
        raise InputError('%s, %s: not valid YAML (%s)'
                         % (source, where, getattr(exc, 'problem', None) or exc)) from None
    except (RecursionError, MemoryError):
        raise InputError('%s: nested too deeply (at most %d levels)'
                         % (source, MAX_DEPTH)) from None
    except (ValueError, TypeError, OverflowError) as exc:
        # The safe loader's constructors raise these for e.g. unhashable or out-of-range keys.
        raise InputError('%s: cannot be read as data (%s)' % (source, exc)) from None
    check_tree(data, source)
    return data


def _bracket_depth(text):
    """The deepest nesting of [ and { in ``text``, quotes not told apart (an upper bound)."""
    depth = deepest = 0
    for char in re.findall(r'[\[\]{}]', text):
        depth = depth + 1 if char in '[{' else max(depth - 1, 0)
        deepest = max(deepest, depth)
    return deepest


def check_tree(data, source):
    """Refuse a document deeper than MAX_DEPTH, larger than MAX_NODES or with non-str keys."""
    stack = [(data, 0)]
    count = 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_NODES:
            raise InputError('%s: more than %d values (aliases count each use)'
                             % (source, MAX_NODES))
        if depth > MAX_DEPTH:
            raise InputError('%s: nested too deeply (at most %d levels)' % (source, MAX_DEPTH))
        if isinstance(node, dict):
            for key, value in node.items():
                if not isinstance(key, str):
                    raise InputError('%s: keys must be text, got %r (%s)'
                                     % (source, key, type(key).__name__))
                stack.append((value, depth + 1))
        elif isinstance(node, list):
            stack.extend((value, depth + 1) for value in node)


def finite_number(value, what):
    """Return ``value`` (an int or float, not a bool) as a finite float, or raise InputError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError('%s must be a number, got %s' % (what, _shown(value)))
    try:
        number = float(value)
    except OverflowError:
        raise InputError('%s = a %d-digit integer is out of range' % (
            what, len(str(abs(value))) if abs(value) < 10 ** 4300 else 4300)) from None
    if not math.isfinite(number):
        raise InputError('%s must be finite, got %r' % (what, value))
    return number


# builtin_interfaces/Duration and Time hold whole seconds in an int32.
MAX_ROS_SECONDS = 2 ** 31 - 1


def ros_duration(value, what):
    """Return ``value`` as seconds [s] that fit a ROS Duration (0 to 2**31 - 1), or raise.

    Checked before any message is built: rclpy raises inside its own conversion otherwise
    (``SystemError`` from ``Duration.nanosec`` for 1e300 s).
    """
    number = finite_number(value, what)
    if not 0.0 <= number <= MAX_ROS_SECONDS:
        raise InputError('%s = %r s does not fit a ROS duration: it must be in [0, %d] s'
                         % (what, value, MAX_ROS_SECONDS))
    return number


def number_list(value, count, what):
    """Return exactly ``count`` finite numbers as floats, or raise InputError."""
    if not isinstance(value, list) or len(value) != count:
        raise InputError('%s must be a list of %d finite numbers, got %s'
                         % (what, count, _shown(value)))
    return [finite_number(v, '%s[%d]' % (what, i)) for i, v in enumerate(value)]


def _shown(value, limit=80):
    try:
        text = repr(value)
    except (RecursionError, ValueError):
        text = '<%s>' % type(value).__name__
    return text if len(text) <= limit else text[:limit] + '...'
