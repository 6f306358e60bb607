"""``dsbeam kin``: the kinematics model on JSON lines (one object in, one object out, per line).

Operations (SI units, frame dsbeam_base, rack order p0, p1, p2, c0, c1, c2):

- ``racks``:  {"length": L, "a": [ax, ay], "b": [bx, by]} -> {"racks": [6]}
- ``config``: {"racks": [6]} -> {"length": L, "a": [..], "b": [..], "residual": r}
- ``tip``:    {"length": L, "a": [..], "b": [..]} -> {"position": [3], "rotation": [[3x3]]}
- ``ik``:     {"position": [3], "direction": [3], "seed": {config}?} ->
              {"length", "a", "b", "converged", "position_error", "direction_error"}
- ``statics``: {config} or {"racks": [6]}, "loads": [{"s": s, "force": [3]}],
              "racks_model": "rigid" | "elastic" | "free", "sample_s": [..]? ->
              {"tip": {"position", "rotation"}, "samples": [[x, y, z], ..], "tensions": [6],
               "tier": "statics_<racks_model>"}

A bad line gets {"error": "<reason>"} and processing goes on with the next line.
"""

import json
import math

import numpy as np

from ..kinematics import Configuration, KinematicsError, configuration_from_racks, solve_ik
from ..kinematics.statics import RACKS_MODELS, solve_statics

OPERATIONS = ('racks', 'config', 'tip', 'ik', 'statics')


class RequestError(ValueError):
    """A JSON request that is malformed for its operation."""


def _field(obj, name):
    if name not in obj:
        raise RequestError('missing field "%s" (have: %s)' % (name, ', '.join(sorted(obj)) or
                                                             'none'))
    return obj[name]


def _numbers(name, value, count=None):
    if isinstance(value, (bool, str)) or value is None:
        raise RequestError('"%s" must be %s, got %s' % (
            name, 'a number' if count is None else 'a list of %d numbers' % count,
            json.dumps(value)))
    if count is None:
        if not isinstance(value, (int, float)):
            raise RequestError('"%s" must be a number, got %s' % (name, json.dumps(value)))
        return float(value)
    if (not isinstance(value, list) or len(value) != count
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise RequestError('"%s" must be a list of %d numbers, got %s'
                           % (name, count, json.dumps(value)))
    return [float(v) for v in value]


def _configuration(obj):
    return Configuration.from_parts(_numbers('length', _field(obj, 'length')),
                                    _numbers('a', _field(obj, 'a'), 2),
                                    _numbers('b', _field(obj, 'b'), 2)).as_vector()


def _config_dict(x):
    return {'length': float(x[0]), 'a': [float(x[1]), float(x[2])],
            'b': [float(x[3]), float(x[4])]}


def handle(operation, obj, geometry, tier):
    """Answer one request ``obj`` (a dict) for ``operation``; raise on a bad request."""
    if not isinstance(obj, dict):
        raise RequestError('each line must be a JSON object, got %s' % type(obj).__name__)
    if operation == 'racks':
        return {'racks': tier.rack_lengths(geometry, _configuration(obj)).tolist()}
    if operation == 'config':
        racks = _numbers('racks', _field(obj, 'racks'), 6)
        method = tier.name if tier.name in ('first_order', 'disk_chain') else 'exact'
        est = configuration_from_racks(geometry, racks, method=method)
        return {**_config_dict(est.x), 'residual': est.residual}
    if operation == 'tip':
        position, rotation = tier.tip_pose(geometry, _configuration(obj))
        return {'position': position.tolist(), 'rotation': rotation.tolist()}
    if operation == 'ik':
        seed = obj.get('seed')
        if seed is not None:
            if not isinstance(seed, dict):
                raise RequestError('"seed" must be a configuration object {"length", "a", "b"}')
            seed = _configuration(seed)
        result = solve_ik(geometry, _numbers('position', _field(obj, 'position'), 3),
                          _numbers('direction', _field(obj, 'direction'), 3), tier=tier,
                          seed=seed)
        return {**_config_dict(result.x), 'converged': bool(result.converged),
                'position_error': result.position_error,
                'direction_error': result.direction_error}
    if operation == 'statics':
        return _statics(obj, geometry)
    raise RequestError('unknown operation %r; choose one of %s' % (operation,
                                                                   ', '.join(OPERATIONS)))


def _statics(obj, geometry):
    model = obj.get('racks_model', 'rigid')
    if model not in RACKS_MODELS:
        raise RequestError('"racks_model" must be one of %s, got %s'
                           % (', '.join(RACKS_MODELS), json.dumps(model)))
    loads = obj.get('loads', [])
    if not isinstance(loads, list):
        raise RequestError('"loads" must be a list of {"s": s, "force": [fx, fy, fz]}')
    if 'racks' in obj:
        source = {'racks': _numbers('racks', obj['racks'], 6)}
    else:
        source = {'configuration': _configuration(obj)}
    result = solve_statics(geometry, loads=loads, racks_model=model, **source)
    out = {'tip': {'position': result.tip_position.tolist(),
                   'rotation': result.tip_rotation.tolist()},
           'tensions': result.tensions.tolist(), 'tier': 'statics_' + model}
    sample_s = obj.get('sample_s')
    if sample_s is not None:
        if not isinstance(sample_s, list) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in sample_s):
            raise RequestError('"sample_s" must be a list of arc lengths in m')
        length = result.s[-1]
        if any(not 0 <= v <= length for v in sample_s):
            raise RequestError('"sample_s" values must lie in [0, L = %.6g] m' % length)
        out['samples'] = result.sample(sample_s).tolist()
    else:
        out['samples'] = result.positions.tolist()
    return out


def _finite_json(value):
    """Replace non-finite floats (never expected) so every output line is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        raise KinematicsError('internal: a non-finite result was produced')
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_json(v) for v in value]
    return value


def answer_line(operation, line, geometry, tier):
    """Answer one input line with one output JSON text (an ``error`` object on a bad line)."""
    try:
        obj = json.loads(line)
    except json.JSONDecodeError as exc:
        return json.dumps({'error': 'not valid JSON: %s' % exc})
    try:
        out = _finite_json(handle(operation, obj, geometry, tier))
    except (RequestError, KinematicsError) as exc:
        return json.dumps({'error': str(exc)})
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError) as exc:
        return json.dumps({'error': 'numerical failure: %s' % exc})
    return json.dumps(out, allow_nan=False)


def run(operation, stdin, stdout, geometry, tier):
    """Process JSON lines from ``stdin`` to ``stdout`` in order; blank lines are skipped."""
    for line in stdin:
        if not line.strip():
            continue
        stdout.write(answer_line(operation, line, geometry, tier) + '\n')
        stdout.flush()
