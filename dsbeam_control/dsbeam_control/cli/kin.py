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
  With ``--physics disks`` (or "physics": "disks" in the request) the statics is the
  disk-resolved one (planar, in the y-z plane: a, b and the forces without x components), the
  arm's disks and rods from the geometry, "disks": {design parameters}? overriding them
  (disk_count, hole_clearance, joint_bending_stiffness, rolling_radius, bay_elements, ...);
  the answer adds "tip_compliance" (3 x 3 in y, z, theta) and "bay_buckling_factor".

A bad line gets {"error": "<reason>"} and processing goes on with the next line: every line
gets exactly one answer, whatever it holds (lines over 1 MiB, nesting deeper than 32 levels and
numbers outside float range are refused as such).
"""

import json
import math

import numpy as np

from ..kinematics import Configuration, KinematicsError, configuration_from_racks, solve_ik
from ..kinematics.statics import RACKS_MODELS, solve_statics
from ..safe_input import InputError, check_tree, finite_number

MAX_LINE = 1 << 20   # [characters] one request line
OPERATIONS = ('racks', 'config', 'tip', 'ik', 'statics')
PHYSICS = ('continuous', 'disks')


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
            _shown(value)))
    try:
        if count is None:
            return finite_number(value, '"%s"' % name)
        if not isinstance(value, list) or len(value) != count:
            raise RequestError('"%s" must be a list of %d numbers, got %s'
                               % (name, count, _shown(value)))
        return [finite_number(v, '"%s"[%d]' % (name, i)) for i, v in enumerate(value)]
    except InputError as exc:
        raise RequestError(str(exc)) from None


def _shown(value):
    text = json.dumps(value)
    return text if len(text) <= 80 else text[:80] + '...'


def _configuration(obj):
    return Configuration.from_parts(_numbers('length', _field(obj, 'length')),
                                    _numbers('a', _field(obj, 'a'), 2),
                                    _numbers('b', _field(obj, 'b'), 2)).as_vector()


def _config_dict(x):
    return {'length': float(x[0]), 'a': [float(x[1]), float(x[2])],
            'b': [float(x[3]), float(x[4])]}


def handle(operation, obj, geometry, tier, physics='continuous'):
    """Answer one request ``obj`` (a dict) for ``operation``; raise on a bad request."""
    if not isinstance(obj, dict):
        raise RequestError('each line must be a JSON object, got %s' % type(obj).__name__)
    if operation == 'racks':
        return {'racks': tier.rack_lengths(geometry, _configuration(obj)).tolist()}
    if operation == 'config':
        racks = _numbers('racks', _field(obj, 'racks'), 6)
        est = configuration_from_racks(geometry, racks, rack_map=tier)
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
        physics = obj.get('physics', physics)
        if physics not in PHYSICS:
            raise RequestError('"physics" must be one of %s, got %s'
                               % (', '.join(PHYSICS), json.dumps(physics)))
        return _statics_disks(obj, geometry) if physics == 'disks' else _statics(obj, geometry)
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
        nominal = float(np.mean(source['racks'][:3]))     # L is the parallel racks' mean
    else:
        source = {'configuration': _configuration(obj)}
        nominal = float(source['configuration'][0])
    result = solve_statics(geometry, loads=loads, racks_model=model, **source)
    out = {'tip': {'position': result.tip_position.tolist(),
                   'rotation': result.tip_rotation.tolist()},
           'tensions': result.tensions.tolist(), 'tier': 'statics_' + model}
    sample_s = obj.get('sample_s')
    if sample_s is not None:
        if not isinstance(sample_s, list):
            raise RequestError('"sample_s" must be a list of arc lengths in m')
        values = [_numbers('sample_s[%d]' % i, v) for i, v in enumerate(sample_s)]
        # Both ends are inclusive. L is the length the caller gave (or the parallel racks'
        # mean); elastic racks strain and the solved grid may end a little short of it (below
        # a micrometre): s = L is the tip all the same.
        grid_end = float(result.s[-1])
        length = max(grid_end, nominal) * (1 + 1e-12)
        if any(not 0 <= v <= length for v in values):
            raise RequestError('"sample_s" values must lie in [0, L = %.9g] m' % nominal)
        out['samples'] = result.sample(np.minimum(values, grid_end)).tolist()
    else:
        out['samples'] = result.positions.tolist()
    return out


def _statics_disks(obj, geometry):
    from ..kinematics.disk_design import DiskDesign
    from ..kinematics.disk_spatial import disk_model
    from ..kinematics.loads import parse_loads
    model = obj.get('racks_model', 'elastic')
    if model not in RACKS_MODELS:
        raise RequestError('"racks_model" must be one of %s, got %s'
                           % (', '.join(RACKS_MODELS), json.dumps(model)))
    overrides = obj.get('disks', {})
    if not isinstance(overrides, dict):
        raise RequestError('"disks" must be a mapping of design parameters, got %s'
                           % _shown(overrides))
    loads = obj.get('loads', [])
    if not isinstance(loads, list):
        raise RequestError('"loads" must be a list of {"s": s, "force": [fx, fy, fz]}')
    if 'racks' in obj:
        # The racks' unloaded configuration; the disk model holds its rack lengths.
        x = configuration_from_racks(geometry, _numbers('racks', obj['racks'], 6)).x.copy()
        # The estimate's rounding out of the y-z plane is not a bend out of it.
        x[[2, 4]] = np.where(np.abs(x[[2, 4]]) < 1e-9, 0.0, x[[2, 4]])
    else:
        x = _configuration(obj)
    params = {'a': [float(x[1]), float(x[2])], 'b': [float(x[3]), float(x[4])],
              'racks': 'rigid' if model == 'rigid' else 'elastic',
              'rod_ends': 'free' if model == 'free' else 'held', **overrides}
    design = DiskDesign.from_geometry(geometry, length=float(x[0]), **params)
    loads = parse_loads(loads, design.length)
    disks, why_3d = disk_model(design, loads)
    state = disks.solve(loads)
    if why_3d is None:
        tip = state.tip_angle
        rotation = [[1.0, 0.0, 0.0], [0.0, math.cos(tip), math.sin(tip)],
                    [0.0, -math.sin(tip), math.cos(tip)]]
        compliance = disks.compliance(state, [design.length])[0]
    else:
        rotation = state.tip_rotation.tolist()
        compliance = disks.tip_compliance(state)
    out = {'tip': {'position': state.tip_position.tolist(), 'rotation': rotation},
           'tensions': state.tensions.tolist(), 'tier': 'statics_disks_' + model,
           'statics': 'planar' if why_3d is None else '3d', 'why_3d': why_3d,
           'tip_compliance': compliance.tolist(), 'disk_count': design.disk_count}
    buckling = float(np.min(disks.bay_buckling(state)))
    out['bay_buckling_factor'] = None if math.isinf(buckling) else buckling
    sample_s = obj.get('sample_s')
    if sample_s is None:
        out['samples'] = state.positions.tolist()
        return out
    if not isinstance(sample_s, list):
        raise RequestError('"sample_s" must be a list of arc lengths in m')
    values = [_numbers('sample_s[%d]' % i, v) for i, v in enumerate(sample_s)]
    if any(not 0 <= v <= design.length * (1 + 1e-12) for v in values):
        raise RequestError('"sample_s" values must lie in [0, L = %.9g] m' % design.length)
    out['samples'] = np.stack([np.interp(values, state.s, state.positions[:, k])
                               for k in range(3)], axis=1).tolist()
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


def answer_line(operation, line, geometry, tier, physics='continuous'):
    """Answer one input line with one output JSON text (an ``error`` object on a bad line)."""
    if len(line) > MAX_LINE:
        return json.dumps({'error': 'line of %d characters; at most %d allowed'
                                    % (len(line), MAX_LINE)})
    try:
        obj = json.loads(line)
        check_tree(obj, 'the request')
    except json.JSONDecodeError as exc:
        return json.dumps({'error': 'not valid JSON: %s' % exc})
    except InputError as exc:
        return json.dumps({'error': str(exc)})
    except RecursionError:
        return json.dumps({'error': 'the request is nested too deeply'})
    except ValueError as exc:   # e.g. an integer of more than 4300 digits
        return json.dumps({'error': 'not usable JSON: %s' % exc})
    try:
        out = _finite_json(handle(operation, obj, geometry, tier, physics))
    except (RequestError, KinematicsError) as exc:
        return json.dumps({'error': str(exc)})
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError) as exc:
        return json.dumps({'error': 'numerical failure: %s' % exc})
    except Exception as exc:  # noqa: BLE001 - every line gets an answer, the rest goes on
        return json.dumps({'error': 'internal error (%s: %s)' % (type(exc).__name__, exc)})
    return json.dumps(out, allow_nan=False)


def run(operation, stdin, stdout, geometry, tier, physics='continuous'):
    """Process JSON lines from ``stdin`` to ``stdout`` in order; blank lines are skipped."""
    for line in stdin:
        if not line.strip():
            continue
        stdout.write(answer_line(operation, line, geometry, tier, physics) + '\n')
        stdout.flush()
