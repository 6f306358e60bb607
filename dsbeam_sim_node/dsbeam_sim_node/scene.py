"""Simulator scenes: a YAML format, its validation with line numbers, and the physics choice.

A scene (all keys optional; SI units, frame dsbeam_base)::

    name: mid-span push
    planar: false               # true: the scene stays in one bending plane
    gravity: {enabled: false, vector: [0, 0, -9.81], mass_per_length: 0.05}   # [m/s^2], [kg/m]
    loads:                      # point loads on the backbone
      - {s: 0.15, force: [1.0, 0.0, 0.0]}                # s [m] from the guide, force [N]
    obstacles:                  # contact, penalty stiffness below; any registered obstacle type
      - {type: sphere, center: [x, y, z], radius: r}
      - {type: cylinder, point: [x, y, z], axis: [ax, ay, az], radius: r}
      - {type: plane, point: [x, y, z], normal: [nx, ny, nz]}   # the arm stays on the normal side
      - {type: box, center: [x, y, z], size: [sx, sy, sz], rotation: [rx, ry, rz]}  # optional turn
    contact_stiffness: 100.0    # [N/m] gain of the contact iteration (speed, not the answer)
    arm_radius: 0.015           # backbone radius used for contact [m]
    racks: rigid                # rigid | elastic (elastic: finite stiffness, rack strain)
    disks:                      # the guide disks resolved (the disks physics), any of:
      hole_clearance: 2.0e-4    #   hole diameter minus rack diameter [m]
      joint_torsion_stiffness: 0.5   # each joint's twist [N m/rad] (absent: rigid)
      bay_buckling: true        #   report the smallest bay buckling factor
      #   disk_count or disk_pitch, joint_bending_stiffness, rolling_radius, bay_elements,
      #   rod_poisson_ratio, statics (auto | planar | 3d): dsbeam_control's disk_design
    physics: auto               # auto | kinematic | statics_rigid | statics_elastic | disks

The scene's **physics** is what the simulator computes; it is not a model tier (the kinematics
library's rack and tip models, :mod:`dsbeam_control.kinematics.tiers`). ``auto`` picks the
cheapest physics that models every element: ``kinematic`` (the unloaded shape from the racks) for
free space, ``statics_rigid`` once there are loads, gravity or obstacles, ``statics_elastic``
when the scene asks for elastic racks, ``disks`` (each rack a beam between the guide disks,
:mod:`dsbeam_control.kinematics.disk_statics`; tens to hundreds of milliseconds a solve, so the
arm state comes at that rate) when the scene has a ``disks`` section: hole clearance, joint
twist and bay buckling exist only there. The disks physics models loads, gravity (lumped at
the disks) and elastic racks, not obstacles. An explicit choice overrides; whatever it does not
model is listed in ``ignored``. ``tier`` is the key's former name and is still read.

The obstacle types and their fields come from :data:`~dsbeam_control.kinematics.obstacles.
OBSTACLE_TYPES`: a new type registered there is a scene type here without a change.
"""

import dataclasses

import numpy as np
import yaml
from dsbeam_control.kinematics.contact import PointContact
from dsbeam_control.kinematics.disk_design import DesignError, DiskDesign
from dsbeam_control.kinematics.obstacles import OBSTACLE_TYPES
from dsbeam_control.safe_input import InputError, finite_number, load_yaml, number_list, read_text

PHYSICS = ('kinematic', 'statics_rigid', 'statics_elastic', 'disks')
_TOP_KEYS = {'name', 'planar', 'gravity', 'loads', 'obstacles', 'contact_stiffness',
             'arm_radius', 'racks', 'physics', 'tier', 'disks'}
# What a scene's disks section may set: the disks themselves. The racks' layout, diameter and
# modulus are the arm's (its geometry), the shape is the racks', rigid or elastic the scene's.
DISK_KEYS = ('disk_count', 'disk_pitch', 'hole_clearance', 'joint_bending_stiffness',
             'joint_torsion_stiffness', 'rolling_radius', 'bay_elements', 'rod_poisson_ratio',
             'statics', 'bay_buckling')
_MODELLED = {'kinematic': set(), 'statics_rigid': {'loads', 'gravity', 'obstacles'},
             'statics_elastic': {'loads', 'gravity', 'obstacles', 'elastic racks'},
             'disks': {'loads', 'gravity', 'elastic racks', 'disks'}}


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
    physics_request: str = 'auto'
    disks: tuple = None         # the disks section's (key, value) pairs; None: no section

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
        if self.disks is not None:
            out.append('disks')
        return out

    def disk_settings(self):
        """The disks section as a dict ({} without one)."""
        return dict(self.disks or ())

    def _disk_features(self):
        settings = self.disk_settings()
        features = [name for key, name in (('hole_clearance', 'hole clearance'),
                                           ('joint_torsion_stiffness', 'joint twist'),
                                           ('bay_buckling', 'bay buckling'))
                    if settings.get(key)]
        return ', '.join(features) or 'resolved disks'

    def choose_physics(self):
        """Return (physics, reason, ignored): what the simulator computes for this scene, why."""
        elements = self.elements()
        if self.physics_request != 'auto':
            physics = self.physics_request
            return physics, 'requested by the scene', [
                e for e in elements if e not in _MODELLED[physics]]
        if self.disks is not None:
            ignored = [e for e in elements if e not in _MODELLED['disks']]
            return 'disks', 'auto: %s need disks%s' % (self._disk_features(), (
                ' (they do not model %s)' % ', '.join(ignored)) if ignored else ''), ignored
        if self.racks == 'elastic':
            needed = 'statics_elastic'
        elif elements:
            needed = 'statics_rigid'
        else:
            needed = 'kinematic'
        reason = ('auto: ' + ', '.join(elements) + ' need ' + needed) if elements else (
            'auto: free space needs only the unloaded shape')
        return needed, reason, []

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


class _Reader:
    """Values of one scene text, each checked; a failure names its line and the reason."""

    def __init__(self, text, source):
        self.root = yaml.compose(text)
        self.source = source

    def fail(self, path, reason):
        raise SceneError('%s, line %d: %s' % (self.source, _line(_node_for(self.root, path)),
                                              reason))

    def number(self, path, value, low=-np.inf, high=np.inf):
        try:
            value = finite_number(value, str(path[-1]))
        except InputError as exc:
            self.fail(path, str(exc))
        if not low <= value <= high:
            self.fail(path, '%s = %r is outside [%g, %g]' % (path[-1], value, low, high))
        return float(value)

    def vector(self, path, value, unit=False):
        try:
            v = np.array(number_list(value, 3, str(path[-1])), dtype=float)
        except InputError as exc:
            self.fail(path, str(exc))
        if unit:
            peak = np.max(np.abs(v))   # scaled first: the norm of 1e300s overflows
            if not peak > 0 or np.linalg.norm(v / peak) * peak < 1e-12:
                self.fail(path, '%s must be a non-zero vector' % path[-1])
            v = v / peak
            v = v / np.linalg.norm(v)
        return v

    def field(self, path, field, value):
        """One obstacle field by its kind (obstacles.FIELD_KINDS)."""
        if field.kind == 'length':
            return self.number(path, value, field.low, field.high)
        v = self.vector(path, value, unit=field.kind == 'direction')
        if field.kind in ('lengths', 'rotation'):
            for k, component in enumerate(v):
                if not field.low <= component <= field.high:
                    self.fail(path, '%s[%d] = %r is outside [%g, %g]' % (
                        path[-1], k, float(component), field.low, field.high))
        return v

    def choice(self, data, key, allowed, what):
        value = data[key]
        if not isinstance(value, str) or value not in allowed:
            self.fail([key], '%s must be %s, got %r' % (what, ' or '.join(
                ', '.join(allowed).rsplit(', ', 1)), value))
        return value


def _gravity(reader, gravity):
    if not isinstance(gravity, dict) or set(gravity) - {'enabled', 'vector', 'mass_per_length'}:
        reader.fail(['gravity'], 'gravity must be a mapping with enabled, vector, mass_per_length')
    enabled = gravity.get('enabled', True)
    if not isinstance(enabled, bool):
        reader.fail(['gravity', 'enabled'], 'gravity.enabled must be true or false')
    out = {'gravity': enabled}
    if 'vector' in gravity:
        out['gravity_vector'] = tuple(reader.vector(['gravity', 'vector'], gravity['vector']))
    if 'mass_per_length' in gravity:
        out['mass_per_length'] = reader.number(['gravity', 'mass_per_length'],
                                               gravity['mass_per_length'], 0.0, 100.0)
    return out


def _loads(reader, loads):
    if not isinstance(loads, list):
        reader.fail(['loads'], 'loads must be a list of {s, force}')
    parsed = []
    for i, load in enumerate(loads):
        if not isinstance(load, dict) or set(load) != {'s', 'force'}:
            reader.fail(['loads', i], 'load %d must have exactly the keys s and force' % i)
        parsed.append({'s': reader.number(['loads', i, 's'], load['s'], 0.0, 10.0),
                       'force': reader.vector(['loads', i, 'force'], load['force']).tolist()})
    return tuple(parsed)


def _obstacles(reader, obstacles):
    if not isinstance(obstacles, list):
        reader.fail(['obstacles'], 'obstacles must be a list')
    parsed = []
    for i, ob in enumerate(obstacles):
        path = ['obstacles', i]
        kind = ob.get('type') if isinstance(ob, dict) else None
        cls = OBSTACLE_TYPES.get(kind) if isinstance(kind, str) else None
        if cls is None:
            reader.fail(path, 'obstacle %d needs type %s' % (i, ' or '.join(
                ', '.join(sorted(OBSTACLE_TYPES)).rsplit(', ', 1))))
        required = {'type'} | {n for n, f in cls.FIELDS.items() if f.default is None}
        if not required <= set(ob) <= {'type'} | set(cls.FIELDS):
            optional = sorted(set(cls.FIELDS) - required)
            reader.fail(path, 'a %s obstacle has exactly the keys %s%s' % (
                kind, ', '.join(sorted(required)), ' (optional: %s)' % ', '.join(optional)
                if optional else ''))
        parsed.append(cls(**{name: reader.field(path + [name], field, ob.get(
            name, field.default)) for name, field in cls.FIELDS.items()}))
    return tuple(parsed)


def _physics_request(reader, data):
    keys = [k for k in ('physics', 'tier') if k in data]
    if len(keys) == 2:
        reader.fail(['tier'], 'give physics or its former name tier, not both')
    return reader.choice(data, keys[0], ('auto',) + PHYSICS, keys[0])


def _scalars(reader, data):
    """The single-valued keys: name, planar, contact_stiffness, arm_radius, racks."""
    out = {}
    if 'name' in data:
        if not isinstance(data['name'], str) or len(data['name']) > 200:
            reader.fail(['name'], 'name must be text of at most 200 characters')
        out['name'] = data['name']
    if 'planar' in data:
        if not isinstance(data['planar'], bool):
            reader.fail(['planar'], 'planar must be true or false, got %r' % data['planar'])
        out['planar'] = data['planar']
    if 'contact_stiffness' in data:
        out['contact_stiffness'] = reader.number(['contact_stiffness'],
                                                 data['contact_stiffness'], 1.0, 1e6)
    if 'arm_radius' in data:
        out['arm_radius'] = reader.number(['arm_radius'], data['arm_radius'], 0.0, 0.1)
    if 'racks' in data:
        out['racks'] = reader.choice(data, 'racks', ('rigid', 'elastic'), 'racks')
    return out


def parse_scene(text, source='scene'):
    """Parse and validate scene YAML text; raise SceneError naming the line and the reason."""
    try:
        # Bounded first (size, depth, values, text keys); then composed again for line numbers.
        data = load_yaml(text, source)
        reader = _Reader(text, source)
    except InputError as exc:
        raise SceneError(str(exc)) from None
    if data is None:
        return Scene()
    if not isinstance(data, dict):
        reader.fail([], 'a scene must be a mapping of keys (%s)' % ', '.join(sorted(_TOP_KEYS)))
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        reader.fail([unknown[0]], 'unknown key %r; allowed: %s' % (unknown[0], ', '.join(sorted(
            _TOP_KEYS))))
    kwargs = _scalars(reader, data)
    if data.get('gravity') is not None:
        kwargs.update(_gravity(reader, data['gravity']))
    kwargs['loads'] = _loads(reader, data.get('loads', []))
    kwargs['obstacles'] = _obstacles(reader, data.get('obstacles', []))
    if 'physics' in data or 'tier' in data:
        kwargs['physics_request'] = _physics_request(reader, data)
    if data.get('disks') is not None:
        kwargs['disks'] = _disks(reader, data['disks'])
    return Scene(**kwargs)


def _disks(reader, disks):
    """The disks section: its keys checked as :class:`DiskDesign` checks them."""
    if not isinstance(disks, dict):
        reader.fail(['disks'], 'disks must be a mapping of %s' % ', '.join(DISK_KEYS))
    unknown = sorted(set(disks) - set(DISK_KEYS))
    if unknown:
        reader.fail(['disks', unknown[0]], 'unknown disks key %r; allowed: %s'
                    % (unknown[0], ', '.join(DISK_KEYS)))
    if 'bay_buckling' in disks and not isinstance(disks['bay_buckling'], bool):
        reader.fail(['disks', 'bay_buckling'], 'disks.bay_buckling must be true or false')
    design = {k: v for k, v in disks.items() if k != 'bay_buckling'}
    try:
        # The default arm's rods: a clearance must fit below their diameter here too.
        DiskDesign.from_mapping(design)
    except DesignError as exc:
        key = next((k for k in design if k in str(exc)), None)
        reader.fail(['disks'] + ([key] if key else []), 'disks: %s' % exc)
    return tuple(sorted(disks.items()))


def load_scene_file(path):
    """Read and parse a scene file; SceneError for an unreadable file too.

    Only a regular UTF-8 file of at most 1 MiB is read (safe_input.read_text).
    """
    try:
        text = read_text(path, 'scene file')
    except InputError as exc:
        raise SceneError(str(exc)) from None
    return parse_scene(text, source=path)
