"""The files the CLI reads: the follow trajectory (YAML), validated whole before any call.

Format::

    speed_scaling: 0.5            # optional, (0, 1]; 0 means 1
    waypoints:                    # 1 or more, times strictly increasing [s]
      - {time: 1.0, tip: [x, y, z], direction: [dx, dy, dz]}
      - {time: 2.0, length: L, a: [ax, ay], b: [bx, by]}
"""

from ..safe_input import (
    InputError,
    finite_number,
    load_yaml,
    number_list,
    read_text,
    ros_duration,
)

InputFileError = InputError
_TIP_KEYS = {'time', 'tip', 'direction'}
_CONFIG_KEYS = {'time', 'length', 'a', 'b'}
FORMAT = 'waypoints: [{time, tip: [3], direction: [3]} or {time, length, a: [2], b: [2]}]'


def read_trajectory(path):
    """Read and check a trajectory file; return {'speed_scaling', 'waypoints': [dict]}."""
    source = 'trajectory file %s' % path
    data = load_yaml(read_text(path, 'trajectory file'), source)
    if not isinstance(data, dict):
        raise InputError('%s: must be a mapping with waypoints (%s), got %s'
                         % (source, FORMAT, type(data).__name__))
    unknown = sorted(set(data) - {'speed_scaling', 'waypoints'})
    if unknown:
        raise InputError('%s: unknown key %r; allowed: speed_scaling, waypoints'
                         % (source, unknown[0]))
    scaling = finite_number(data.get('speed_scaling', 1.0), '%s: speed_scaling' % source)
    waypoints = data.get('waypoints')
    if not isinstance(waypoints, list) or not waypoints:
        raise InputError('%s: waypoints must be a non-empty list (%s)' % (source, FORMAT))
    parsed = [_waypoint(wp, '%s: waypoint %d' % (source, k)) for k, wp in enumerate(waypoints)]
    return {'speed_scaling': scaling, 'waypoints': parsed}


def _waypoint(wp, where):
    if not isinstance(wp, dict):
        raise InputError('%s must be a mapping (%s)' % (where, FORMAT))
    keys = set(wp)
    if keys == _TIP_KEYS:
        return {'time': ros_duration(wp['time'], where + ' time'),
                'tip': number_list(wp['tip'], 3, where + ' tip'),
                'direction': number_list(wp['direction'], 3, where + ' direction')}
    if keys == _CONFIG_KEYS:
        return {'time': ros_duration(wp['time'], where + ' time'),
                'length': finite_number(wp['length'], where + ' length'),
                'a': number_list(wp['a'], 2, where + ' a'),
                'b': number_list(wp['b'], 2, where + ' b')}
    raise InputError('%s has keys %s; it needs exactly {%s} or {%s}' % (
        where, sorted(keys), ', '.join(sorted(_TIP_KEYS)), ', '.join(sorted(_CONFIG_KEYS))))
