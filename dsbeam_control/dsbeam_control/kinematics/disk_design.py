"""A disk-resolved arm design: rods, guide disks, joints and holes (no ROS inside).

The parameters of :mod:`.disk_statics`, validated once. A design is a plain mapping (YAML or
keyword arguments; SI units, the frames of model.md)::

    length: 0.3                   # exposed length L [m]
    body_length: 0.4              # arm body length Lam [m] (sets the convergent rods' slope)
    disk_count: 30                # exposed disks, the distal one included; or disk_pitch [m]
    rod_diameter: 1.0e-3          # NiTi core [m]
    rod_modulus: 7.5e+10          # [Pa]
    layout: triangle              # the six racks of model.md (rack_circumradius), prototype
    #   (the paper's: two triads mirrored about the y-z plane, rod_offset, triad_gap), or a list:
    #   - {proximal: [x, y], distal: [x, y], held: true}   # body offsets at sigma = 0 and Lam
    rack_circumradius: 0.012      # for layout: triangle [m]
    rod_offset: 0.01              # for layout: prototype, the paper's a0 [m]
    triad_gap: 0.01               # for layout: prototype, between the two triads (x) [m]
    racks: elastic                # elastic | rigid: the held rods' axial stiffness
    rod_ends: held                # held | free: every rod's proximal end (a layout entry's
                                  # "held" overrides it)
    hole_clearance: 0.0           # hole diameter minus rod diameter [m]
    joint_bending_stiffness: 0.0  # each backbone joint [N m / rad]
    joint_torsion_stiffness: ~    # each joint's twist [N m / rad]; absent: torsionally rigid
    rod_poisson_ratio: 0.3        # the rods' shear modulus E / (2 (1 + nu)), for their torsion
    statics: auto                 # auto | planar | 3d: which disk model (auto: planar unless
                                  # the design needs 3D: twist, an out-of-plane bend)
    rolling_radius: 0.0           # the joint's rolling-contact radius [m] (0: a pin)
    bay_elements: 2               # beam elements per rod between two disks
    a: [0, 0]                     # the unloaded configuration's curvature (model.md section 5)
    b: [0, 0]                     #   [1/m], [1/m^2]; the planar model bends in y-z: a, b = (ax, 0)

The planar model takes loads in the y-z plane, the 3D one any (:func:`needs_3d` says why a
design or a question needs 3D).

The prototype's triad (the paper, Section II): parallel rods at y = -a0/2 and +a0/2, the
convergent rod from +a0/2 at sigma = 0 to -a0/2 at the distal disk; the second triad is its
mirror image across the y-z plane (x = -gap/2 and +gap/2), so the y-z plane is a symmetry plane.

Rod j runs at body offset ``proximal + (distal - proximal) sigma / Lam`` (sigma the body
coordinate, 0 at the proximal end, Lam at the distal disk), exactly as model.md's racks; with
the exposed length L the guide sits at sigma = Lam - L.
"""

import dataclasses
import math

import numpy as np

from .validation import KinematicsError

RACK_MODES = ('elastic', 'rigid')
ROD_ENDS = ('held', 'free')
STATICS = ('auto', 'planar', '3d')

# name -> (low, high): inclusive ranges of the scalar parameters.
_RANGES = {
    'length': (1e-3, 5.0),
    'body_length': (1e-3, 5.0),
    'disk_pitch': (1e-4, 1.0),
    'rod_diameter': (1e-5, 0.05),
    'rod_modulus': (1e3, 1e13),
    'rack_circumradius': (1e-4, 0.1),
    'rod_offset': (1e-5, 0.1),
    'triad_gap': (0.0, 0.1),
    'hole_clearance': (0.0, 0.05),
    'joint_bending_stiffness': (0.0, 1e6),
    'joint_torsion_stiffness': (0.0, 1e6),
    'rod_poisson_ratio': (0.0, 0.5),
    'rolling_radius': (0.0, 0.5),
}
_INTEGERS = {'disk_count': (1, 400), 'bay_elements': (1, 8)}
_KEYS = set(_RANGES) | set(_INTEGERS) | {'layout', 'racks', 'rod_ends', 'a', 'b', 'statics'}


class DesignError(KinematicsError):
    """A design parameter is missing, unknown, of the wrong type or outside its range."""


@dataclasses.dataclass(frozen=True)
class Rod:
    """One rod: body offsets (x, y) [m] at sigma = 0 and sigma = Lam, and its proximal end."""

    proximal: tuple
    distal: tuple
    held: bool = True


@dataclasses.dataclass(frozen=True)
class DiskDesign:
    """A validated design; build it with :meth:`from_mapping` (see the module docstring)."""

    length: float = 0.3
    body_length: float = 0.4
    disk_pitch: float = 0.01
    rod_diameter: float = 1.0e-3
    rod_modulus: float = 7.5e10
    rods: tuple = ()
    racks: str = 'elastic'
    hole_clearance: float = 0.0
    joint_bending_stiffness: float = 0.0
    rolling_radius: float = 0.0
    bay_elements: int = 2
    a: tuple = (0.0, 0.0)
    b: tuple = (0.0, 0.0)
    joint_torsion_stiffness: float = None     # None: torsionally rigid joints
    rod_poisson_ratio: float = 0.3
    statics: str = 'auto'

    # ------------------------------------------------------------------------------ building
    @classmethod
    def from_mapping(cls, params=None, **overrides):
        """Return the design of a mapping (a YAML document's) with keyword overrides.

        Raises
        ------
        DesignError
            Naming the parameter, what it was and what is allowed.
        """
        params = dict(params or {})
        params.update(overrides)
        if params.get('joint_torsion_stiffness', 0.0) is None:
            del params['joint_torsion_stiffness']       # YAML's ~: rigid, as when absent
        unknown = sorted(set(params) - _KEYS)
        if unknown:
            raise DesignError('unknown design parameter(s) %s; allowed: %s'
                              % (', '.join(unknown), ', '.join(sorted(_KEYS))))
        values = _scalars(params)
        length = values.get('length', cls.length)
        body = values.get('body_length', cls.body_length)
        if length > body:
            raise DesignError('length (%g m) must not exceed body_length (%g m)' % (length, body))
        if 'disk_count' in values and 'disk_pitch' in values:
            raise DesignError('give disk_count or disk_pitch, not both')
        pitch = (length / values.pop('disk_count') if 'disk_count' in values
                 else values.pop('disk_pitch', cls.disk_pitch))
        if pitch > length * (1 + 1e-12):
            raise DesignError('disk_pitch (%g m) must not exceed the exposed length (%g m): the '
                              'arm needs its distal disk' % (pitch, length))
        bay_elements = values.pop('bay_elements', cls.bay_elements)
        ends = params.get('rod_ends', 'held')
        rods = _rods(params.get('layout', 'triangle'), ends == 'held',
                     values.pop('rack_circumradius', 0.012), values.pop('rod_offset', 0.01),
                     values.pop('triad_gap', 0.01))
        clearance = values.get('hole_clearance', 0.0)
        if values.get('rolling_radius', 0.0) > pitch / 2:
            raise DesignError('rolling_radius (%g m) must be at most half the disk pitch (%g m)'
                              % (values['rolling_radius'], pitch / 2))
        a = _pair('a', params.get('a', (0.0, 0.0)))
        b = _pair('b', params.get('b', (0.0, 0.0)))
        design = cls(disk_pitch=pitch, rods=rods, racks=params.get('racks', 'elastic'),
                     bay_elements=bay_elements, a=a, b=b,
                     statics=params.get('statics', 'auto'), **values)
        if clearance >= design.rod_diameter:
            raise DesignError('hole_clearance (%g m) must be below the rod diameter (%g m)'
                              % (clearance, design.rod_diameter))
        return design

    @classmethod
    def from_geometry(cls, geometry, length=None, **overrides):
        """The design of an :class:`~.geometry.ArmGeometry`: its racks, pitch, rods and length."""
        params = {'length': geometry.length_max if length is None else length,
                  'body_length': geometry.body_length, 'disk_pitch': geometry.disk_pitch,
                  'rod_diameter': geometry.rack_core_diameter,
                  'rod_modulus': geometry.rack_youngs_modulus,
                  'rack_circumradius': geometry.rack_circumradius}
        if 'disk_count' in overrides:
            params.pop('disk_pitch')
        params.update(overrides)
        return cls.from_mapping(params)

    # ------------------------------------------------------------------------------- derived
    @property
    def rod_ei(self):
        """Bending stiffness of one rod [N m^2]."""
        return self.rod_modulus * math.pi * self.rod_diameter ** 4 / 64

    @property
    def rod_ea(self):
        """Axial stiffness of one rod [N]."""
        return self.rod_modulus * math.pi * self.rod_diameter ** 2 / 4

    @property
    def rod_shear_modulus(self):
        """The rods' shear modulus E / (2 (1 + nu)) [Pa]."""
        return self.rod_modulus / (2 * (1 + self.rod_poisson_ratio))

    @property
    def total_ei(self):
        """The rods' bending stiffness together, the continuous model's EI [N m^2]."""
        return len(self.rods) * self.rod_ei

    @property
    def stations(self):
        """Arc lengths [m] of the guide exit (0) and the exposed disks, ascending, (K + 1,)."""
        count = int(math.floor(self.length / self.disk_pitch * (1 + 1e-9)))
        disks = self.length - self.disk_pitch * np.arange(count)
        # A disk closer than 1e-6 pitch to the guide plane is the guide's: not exposed.
        disks = disks[disks > 1e-6 * self.disk_pitch]
        return np.concatenate([[0.0], disks[::-1]])

    @property
    def disk_count(self):
        """Exposed disks, the distal one included."""
        return len(self.stations) - 1

    def offsets(self, s):
        """Rod body offsets (x, y) [m] at arc lengths s (K,) of this length: (R, K, 2)."""
        sigma = self.body_length - self.length + np.asarray(s, dtype=float)
        prox = np.array([r.proximal for r in self.rods])
        dist = np.array([r.distal for r in self.rods])
        return prox[:, None] + (dist - prox)[:, None] * (sigma / self.body_length)[None, :, None]

    def slopes(self):
        """Rod offset slopes d'(x, y) along s, (R, 2) [1]."""
        prox = np.array([r.proximal for r in self.rods])
        dist = np.array([r.distal for r in self.rods])
        return (dist - prox) / self.body_length

    def as_mapping(self):
        """The design as a YAML-ready mapping (disk_pitch, an explicit layout)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name != 'rods'}
        out['a'], out['b'] = list(self.a), list(self.b)
        out['layout'] = [{'proximal': list(r.proximal), 'distal': list(r.distal),
                          'held': r.held} for r in self.rods]
        return out


def mirror_symmetric(design):
    """Whether the rods are their own mirror image across the y-z plane (x -> -x)."""
    def key(rod, sign):
        return (round(sign * rod.proximal[0], 12), round(rod.proximal[1], 12),
                round(sign * rod.distal[0], 12), round(rod.distal[1], 12), rod.held)
    return (sorted(key(r, 1.0) for r in design.rods)
            == sorted(key(r, -1.0) for r in design.rods))


def needs_3d(design, loads=(), whole_motion=False):
    """Why this design (under these loads) needs the 3D disk model: a reason, or None.

    The planar model is exact in the y-z plane for a design that bends in it, its joints
    torsionally rigid, loaded in that plane, and cheaper; ``statics: 3d`` asks for 3D
    regardless. Its in-plane figures hold for any layout (the out-of-plane bending is condensed
    into the rods' compliance), but a layout that is not mirror-symmetric about the plane (the
    triangle's convergent racks turn about the axis) also moves out of it under an in-plane
    load: ``whole_motion`` asks for that motion too (a simulator's shape).
    """
    reasons = []
    if design.statics == '3d':
        reasons.append('statics: 3d was asked for')
    if design.joint_torsion_stiffness is not None:
        reasons.append('the joints twist (joint_torsion_stiffness %g N m/rad)'
                       % design.joint_torsion_stiffness)
    if design.a[1] != 0.0 or design.b[1] != 0.0:
        reasons.append('the unloaded shape bends out of the y-z plane (a, b with y parts %g, %g)'
                       % (design.a[1], design.b[1]))
    for load in loads:
        force = load.force if hasattr(load, 'force') else load.get('force', (0.0,))
        if float(force[0]) != 0.0:
            reasons.append('a load has an out-of-plane force (fx = %g N)' % float(force[0]))
            break
    if design.disk_count < 2 and not mirror_symmetric(design):
        # The planar model condenses the out-of-plane bending as the continuous arm's; one
        # joint is not that (the default triangle: 20 % off in the tip stiffness, against
        # 0.03 % from two disks on).
        reasons.append('one disk and a layout that is not mirror-symmetric about the y-z '
                       'plane: its out-of-plane bending is the single joint\'s')
    if whole_motion and not mirror_symmetric(design):
        reasons.append('the rack layout is not mirror-symmetric about the y-z plane: an '
                       'in-plane load moves it out of the plane too')
    return '; '.join(reasons) or None


def _scalars(params):
    """The checked scalar parameters of a mapping (numbers, integers, choices)."""
    values = {}
    for name, (low, high) in _RANGES.items():
        if name in params:
            values[name] = _number(name, params[name], low, high)
    for name, (low, high) in _INTEGERS.items():
        if name in params:
            values[name] = _integer(name, params[name], low, high)
    for name, choices in (('racks', RACK_MODES), ('rod_ends', ROD_ENDS),
                          ('statics', STATICS)):
        if name in params and params[name] not in choices:
            raise DesignError('%s must be one of %s, got %r'
                              % (name, ', '.join(choices), params[name]))
    return values


def _number(name, value, low, high):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DesignError('design parameter %s must be a number, got %r' % (name, value))
    value = float(value)
    if not (math.isfinite(value) and low <= value <= high):
        raise DesignError('design parameter %s = %r is outside the allowed range [%g, %g]'
                          % (name, value, low, high))
    return value


def _integer(name, value, low, high):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (
            isinstance(value, float) and not value.is_integer()):
        raise DesignError('design parameter %s must be an integer, got %r' % (name, value))
    if not low <= value <= high:
        raise DesignError('design parameter %s = %r is outside the allowed range [%d, %d]'
                          % (name, value, low, high))
    return int(value)


def _pair(name, value):
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, '__len__') or len(value) != 2:
        raise DesignError('design parameter %s must be a list of 2 numbers, got %r'
                          % (name, value))
    return tuple(_number('%s[%d]' % (name, i), v, -1e4, 1e4) for i, v in enumerate(value))


def _rods(layout, held, rho, offset, gap):
    """The rods of a layout: 'triangle', 'prototype' or a list of rod mappings."""
    if layout == 'prototype':
        rods = []
        for x in (-gap / 2, gap / 2):
            rods += [Rod((x, -offset / 2), (x, -offset / 2), held),
                     Rod((x, offset / 2), (x, offset / 2), held),
                     Rod((x, offset / 2), (x, -offset / 2), held)]
        return tuple(rods)
    if layout == 'triangle':
        phi = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
        corners = rho * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        parallel = [Rod(tuple(c), tuple(c), held) for c in corners]
        # Convergent rack i: from P_{i+1} at the proximal end to P_i at the tip.
        convergent = [Rod(tuple(corners[(i + 1) % 3]), tuple(corners[i]), held)
                      for i in range(3)]
        return tuple(parallel + convergent)
    if isinstance(layout, str) or not isinstance(layout, (list, tuple)) or not layout:
        raise DesignError('layout must be "triangle", "prototype" or a non-empty list of rods '
                          '{proximal: [x, y], distal: [x, y], held: true}, got %r' % (layout,))
    if len(layout) > 64:
        raise DesignError('layout has %d rods; at most 64 are allowed' % len(layout))
    rods = []
    for i, entry in enumerate(layout):
        if not isinstance(entry, dict) or not {'proximal', 'distal'} <= set(entry) or (
                set(entry) - {'proximal', 'distal', 'held'}):
            raise DesignError('layout rod %d must be {proximal: [x, y], distal: [x, y], '
                              'held: true|false}, got %r' % (i, entry))
        rod_held = entry.get('held', held)
        if not isinstance(rod_held, bool):
            raise DesignError('layout rod %d: held must be true or false, got %r'
                              % (i, rod_held))
        rods.append(Rod(_pair('layout rod %d proximal' % i, entry['proximal']),
                        _pair('layout rod %d distal' % i, entry['distal']), rod_held))
    return tuple(rods)


__all__ = ['DesignError', 'DiskDesign', 'RACK_MODES', 'ROD_ENDS', 'Rod', 'STATICS',
           'mirror_symmetric', 'needs_3d']
