"""Simulator scenes: a YAML format, its validation with line numbers, and the tier choice.

A scene (all keys optional; SI units, frame dsbeam_base)::

    name: mid-span push
    planar: false               # true: the scene stays in one bending plane
    gravity: {enabled: false, vector: [0, 0, -9.81], mass_per_length: 0.05}   # [m/s^2], [kg/m]
    loads:                      # point loads on the backbone
      - {s: 0.15, force: [1.0, 0.0, 0.0]}                # s [m] from the guide, force [N]
    obstacles:                  # contact, penalty stiffness below
      - {type: sphere, center: [x, y, z], radius: r}
      - {type: cylinder, point: [x, y, z], axis: [ax, ay, az], radius: r}
      - {type: plane, point: [x, y, z], normal: [nx, ny, nz]}   # the arm stays on the normal side
    contact_stiffness: 100.0    # [N/m] gain of the contact iteration (speed, not the answer)
    arm_radius: 0.015           # backbone radius used for contact [m]
    racks: rigid                # rigid | elastic (elastic: finite stiffness, rack strain)
    tier: auto                  # auto | kinematic | statics_rigid | statics_elastic

``auto`` picks the cheapest tier that models every element: ``kinematic`` (the unloaded shape
from the racks) for free space, ``statics_rigid`` once there are loads, gravity or obstacles,
``statics_elastic`` when the scene asks for elastic racks. An explicit tier overrides; whatever
it does not model is listed in ``ignored``.
"""

import dataclasses

import numpy as np
import yaml
from dsbeam_control.kinematics.contact import Obstacle, PointContact
from dsbeam_control.safe_input import InputError, finite_number, load_yaml, number_list, read_text

TIERS = ('kinematic', 'statics_rigid', 'statics_elastic')
_TOP_KEYS = {'name', 'planar', 'gravity', 'loads', 'obstacles', 'contact_stiffness',
             'arm_radius', 'racks', 'tier'}
_OBSTACLE_KEYS = {'sphere': {'type', 'center', 'radius'},
                  'cylinder': {'type', 'point', 'axis', 'radius'},
                  'plane': {'type', 'point', 'normal'}}


class SceneError(ValueError):
    """A malformed scene; the message names the line and the reason."""


@dataclasses.dataclass(frozen=True)
class Scene:
    """A validated scene; see the module docstring for the fields."""

    name: str = 'free space'
    planar: bool = False
    gravity: bool = False
    gravity_vector: tuple = (0.0, 0.0, -9.81)
    mass_per_length: float = 0.05
    loads: tuple = ()
    obstacles: tuple = ()
    contact_stiffness: float = 100.0
    arm_radius: float = 0.015
    racks: str = 'rigid'
    tier_request: str = 'auto'

    def elements(self):
        """Return what the scene contains: loads, gravity, obstacles, elastic racks."""
        out = []
        if self.loads:
            out.append('loads')
        if self.gravity:
            out.append('gravity')
        if self.obstacles:
            out.append('obstacles')
        if self.racks == 'elastic':
            out.append('elastic racks')
        return out

    def choose_tier(self):
        """Return (tier, reason, ignored): the tier run for this scene and why."""
        elements = self.elements()
        if self.racks == 'elastic':
            needed = 'statics_elastic'
        elif elements:
            needed = 'statics_rigid'
        else:
            needed = 'kinematic'
        if self.tier_request == 'auto':
            reason = ('auto: ' + ', '.join(elements) + ' need ' + needed) if elements else (
                'auto: free space needs only the unloaded shape')
            return needed, reason, []
        tier = self.tier_request
        models = {'kinematic': set(), 'statics_rigid': {'loads', 'gravity', 'obstacles'},
                  'statics_elastic': {'loads', 'gravity', 'obstacles', 'elastic racks'}}[tier]
        ignored = [e for e in elements if e not in models]
        return tier, 'requested by the scene', ignored

    def contact(self):
        """Return the obstacles as a point-contact model, or None without obstacles."""
        if not self.obstacles:
            return None
        return PointContact(self.obstacles, self.contact_stiffness, self.arm_radius)

    def distributed_load(self):
        """Gravity as a force per length [N/m] in dsbeam_base, or zeros."""
        if not self.gravity:
            return np.zeros(3)
        return self.mass_per_length * np.asarray(self.gravity_vector, dtype=float)


def _line(node):
    return node.start_mark.line + 1 if node is not None else 0


def _node_for(root, path):
    """Return the YAML node at ``path`` (keys and indices), for error line numbers."""
    node = root
    for key in path:
        if isinstance(node, yaml.MappingNode):
            node = next((v for k, v in node.value if k.value == key), node)
        elif isinstance(node, yaml.SequenceNode) and isinstance(key, int) and key < len(
                node.value):
            node = node.value[key]
    return node


def parse_scene(text, source='scene'):
    """Parse and validate scene YAML text; raise SceneError naming the line and the reason."""
    try:
        # Bounded first (size, depth, values, text keys); then composed again for line numbers.
        data = load_yaml(text, source)
        root = yaml.compose(text)
    except InputError as exc:
        raise SceneError(str(exc)) from None
    if data is None:
        return Scene()

    def fail(path, reason):
        raise SceneError('%s, line %d: %s' % (source, _line(_node_for(root, path)), reason))

    if not isinstance(data, dict):
        fail([], 'a scene must be a mapping of keys (%s)' % ', '.join(sorted(_TOP_KEYS)))
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        fail([unknown[0]], 'unknown key %r; allowed: %s' % (unknown[0], ', '.join(sorted(
            _TOP_KEYS))))

    def number(path, value, low=-np.inf, high=np.inf):
        try:
            value = finite_number(value, str(path[-1]))
        except InputError as exc:
            fail(path, str(exc))
        if not low <= value <= high:
            fail(path, '%s = %r is outside [%g, %g]' % (path[-1], value, low, high))
        return float(value)

    def vector(path, value, unit=False):
        try:
            v = np.array(number_list(value, 3, str(path[-1])), dtype=float)
        except InputError as exc:
            fail(path, str(exc))
        if unit:
            peak = np.max(np.abs(v))   # scaled first: the norm of 1e300s overflows
            if not peak > 0 or np.linalg.norm(v / peak) * peak < 1e-12:
                fail(path, '%s must be a non-zero vector' % path[-1])
            v = v / peak
            v = v / np.linalg.norm(v)
        return v

    kwargs = {}
    if 'name' in data:
        if not isinstance(data['name'], str) or len(data['name']) > 200:
            fail(['name'], 'name must be text of at most 200 characters')
        kwargs['name'] = data['name']
    if 'planar' in data:
        if not isinstance(data['planar'], bool):
            fail(['planar'], 'planar must be true or false, got %r' % data['planar'])
        kwargs['planar'] = data['planar']
    gravity = data.get('gravity')
    if gravity is not None:
        if not isinstance(gravity, dict) or set(gravity) - {'enabled', 'vector',
                                                            'mass_per_length'}:
            fail(['gravity'], 'gravity must be a mapping with enabled, vector, mass_per_length')
        enabled = gravity.get('enabled', True)
        if not isinstance(enabled, bool):
            fail(['gravity', 'enabled'], 'gravity.enabled must be true or false')
        kwargs['gravity'] = enabled
        if 'vector' in gravity:
            kwargs['gravity_vector'] = tuple(vector(['gravity', 'vector'], gravity['vector']))
        if 'mass_per_length' in gravity:
            kwargs['mass_per_length'] = number(['gravity', 'mass_per_length'],
                                               gravity['mass_per_length'], 0.0, 100.0)
    loads = data.get('loads', [])
    if not isinstance(loads, list):
        fail(['loads'], 'loads must be a list of {s, force}')
    parsed = []
    for i, load in enumerate(loads):
        if not isinstance(load, dict) or set(load) != {'s', 'force'}:
            fail(['loads', i], 'load %d must have exactly the keys s and force' % i)
        parsed.append({'s': number(['loads', i, 's'], load['s'], 0.0, 10.0),
                       'force': vector(['loads', i, 'force'], load['force']).tolist()})
    kwargs['loads'] = tuple(parsed)
    obstacles = data.get('obstacles', [])
    if not isinstance(obstacles, list):
        fail(['obstacles'], 'obstacles must be a list')
    parsed_obstacles = []
    for i, ob in enumerate(obstacles):
        kind = ob.get('type') if isinstance(ob, dict) else None
        if not isinstance(kind, str) or kind not in _OBSTACLE_KEYS:
            fail(['obstacles', i], 'obstacle %d needs type sphere, cylinder or plane' % i)
        if set(ob) != _OBSTACLE_KEYS[kind]:
            fail(['obstacles', i], 'a %s obstacle has exactly the keys %s' % (
                kind, ', '.join(sorted(_OBSTACLE_KEYS[kind]))))
        path = ['obstacles', i]
        if kind == 'sphere':
            parsed_obstacles.append(Obstacle(kind, vector(path + ['center'], ob['center']),
                                             np.zeros(3), number(path + ['radius'],
                                                                 ob['radius'], 1e-4, 10.0)))
        elif kind == 'cylinder':
            parsed_obstacles.append(Obstacle(kind, vector(path + ['point'], ob['point']),
                                             vector(path + ['axis'], ob['axis'], unit=True),
                                             number(path + ['radius'], ob['radius'], 1e-4, 10.0)))
        else:
            parsed_obstacles.append(Obstacle(kind, vector(path + ['point'], ob['point']),
                                             vector(path + ['normal'], ob['normal'], unit=True),
                                             0.0))
    kwargs['obstacles'] = tuple(parsed_obstacles)
    if 'contact_stiffness' in data:
        kwargs['contact_stiffness'] = number(['contact_stiffness'], data['contact_stiffness'],
                                             1.0, 1e6)
    if 'arm_radius' in data:
        kwargs['arm_radius'] = number(['arm_radius'], data['arm_radius'], 0.0, 0.1)
    if 'racks' in data:
        if not isinstance(data['racks'], str) or data['racks'] not in ('rigid', 'elastic'):
            fail(['racks'], 'racks must be rigid or elastic, got %r' % data['racks'])
        kwargs['racks'] = data['racks']
    if 'tier' in data:
        if not isinstance(data['tier'], str) or data['tier'] not in ('auto',) + TIERS:
            fail(['tier'], 'tier must be auto or one of %s, got %r' % (', '.join(TIERS),
                                                                        data['tier']))
        kwargs['tier_request'] = data['tier']
    return Scene(**kwargs)


def load_scene_file(path):
    """Read and parse a scene file; SceneError for an unreadable file too.

    Only a regular UTF-8 file of at most 1 MiB is read (safe_input.read_text).
    """
    try:
        text = read_text(path, 'scene file')
    except InputError as exc:
        raise SceneError(str(exc)) from None
    return parse_scene(text, source=path)
