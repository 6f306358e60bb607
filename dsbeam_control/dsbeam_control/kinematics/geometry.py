"""Arm geometry: the validated, immutable parameters of one arm and its rack layout.

Frames and layout follow model.md sections 2 and 3: parallel rack i sits at
``P_i = rho (cos phi_i, sin phi_i)``, ``phi_i = pi/2 + 2 pi i / 3``; convergent rack i runs from
``P_{i+1}`` at the proximal end of the body to ``P_i`` at the tip.
"""

import dataclasses
import math
from importlib import resources

import numpy as np
import yaml

from .validation import GeometryError

RACK_NAMES = ('rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2')

# Allowed ranges (inclusive unless noted), wide enough for any arm of this family.
_RANGES = {
    'rack_circumradius': (1e-4, 0.1),
    'body_length': (1e-3, 5.0),
    'length_min': (1e-4, 5.0),
    'length_max': (1e-4, 5.0),
    'disk_pitch': (1e-4, 0.5),
    'pinion_radius': (1e-4, 0.1),
    'encoder_counts': (1, 2**31),
    'bend_limit': (1e-6, 0.999),
    'rack_max_velocity': (1e-6, 10.0),
    'rack_max_acceleration': (1e-6, 1000.0),
    'rack_max_jerk': (1e-6, 1e6),
    'rack_youngs_modulus': (1e6, 1e13),
    'rack_core_diameter': (1e-5, 0.05),
    'bending_stiffness': (1e-9, 1e6),
}


# [m] beyond the racks' reachable range before a rack position is implausible (see
# ArmGeometry.rack_position_bounds): far above encoder quantisation, noise and rack strain.
RACK_BOUND_MARGIN = 0.01


@dataclasses.dataclass(frozen=True)
class ArmGeometry:
    """Parameters of one six-rack arm (SI units); see model.md section 10 for the default.

    Build it with :meth:`default` or :meth:`load`; direct construction validates too.
    ``bending_stiffness`` None means the six NiTi cores: ``6 E pi d^4 / 64``.
    """

    rack_circumradius: float
    body_length: float
    length_min: float
    length_max: float
    disk_pitch: float
    pinion_radius: float
    encoder_counts: int
    bend_limit: float
    rack_max_velocity: float
    rack_max_acceleration: float
    rack_max_jerk: float
    rack_youngs_modulus: float
    rack_core_diameter: float
    bending_stiffness: float | None = None

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == 'bending_stiffness' and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise GeometryError('geometry parameter %s must be a number, got %r'
                                    % (field.name, value))
            low, high = _RANGES[field.name]
            if not (math.isfinite(value) and low <= value <= high):
                raise GeometryError('geometry parameter %s = %r is outside the allowed range '
                                    '[%g, %g]' % (field.name, value, low, high))
        if isinstance(self.encoder_counts, float) and not self.encoder_counts.is_integer():
            raise GeometryError('geometry parameter encoder_counts = %r must be an integer'
                                % self.encoder_counts)
        if not self.length_min < self.length_max <= self.body_length:
            raise GeometryError(
                'geometry needs length_min < length_max <= body_length, got length_min = %g, '
                'length_max = %g, body_length = %g' % (self.length_min, self.length_max,
                                                       self.body_length))
        object.__setattr__(self, 'encoder_counts', int(self.encoder_counts))
        # Derived layout, computed once: the object is immutable.
        phi = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
        parallel = self.rack_circumradius * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        slope = (parallel - np.roll(parallel, -1, axis=0)) / self.body_length
        proximal = np.roll(parallel, -1, axis=0)       # P_{i+1}: convergent rack i at sigma = 0
        for arr in (parallel, slope, proximal):
            arr.setflags(write=False)
        object.__setattr__(self, '_parallel', parallel)
        object.__setattr__(self, '_slope', slope)
        object.__setattr__(self, '_proximal', proximal)
        object.__setattr__(self, '_slopes6', np.concatenate([np.zeros((3, 2)), slope]))
        # Public derived constants of the rack map's kernels (read-only arrays):
        # perp_parallel (3, 2), perp_proximal (3, 2), perp_slope (3, 2): rows perp(d) = (d_y,
        # -d_x) of the parallel offsets, the convergent racks' proximal offsets and slopes, so
        # that the 2D cross product u x d is the matrix product perp(d) @ u;
        # convergent_stretch (3,): sqrt(1 + |d'|^2), a convergent rack's length per unit s.
        for name, arr in (('parallel', parallel), ('proximal', proximal), ('slope', slope)):
            perp = np.stack([arr[:, 1], -arr[:, 0]], axis=1)
            perp.setflags(write=False)
            object.__setattr__(self, 'perp_' + name, perp)
        stretch = np.sqrt(1 + np.sum(slope ** 2, axis=1))
        stretch.setflags(write=False)
        object.__setattr__(self, 'convergent_stretch', stretch)

    # ----------------------------------------------------------------------------- construction
    @classmethod
    def default(cls):
        """Return the embedded default arm (``data/default_arm.yaml``)."""
        return cls.load()

    @classmethod
    def load(cls, path=None, **overrides):
        """Load a geometry YAML file (default: the embedded arm) and apply keyword overrides.

        Parameters
        ----------
        path : str or None
            A YAML mapping of parameter names to values; missing names take the default.
        **overrides
            Parameter values that replace those of the file.

        Raises
        ------
        GeometryError
            For an unreadable file, an unknown parameter name or a value out of range.
        """
        text = resources.files(__package__).joinpath('data/default_arm.yaml').read_text()
        params = yaml.safe_load(text)
        if path is not None:
            try:
                with open(path) as stream:
                    loaded = yaml.safe_load(stream)
            except (OSError, yaml.YAMLError) as exc:
                raise GeometryError('cannot read geometry file %s: %s' % (path, exc)) from None
            if loaded is None:
                loaded = {}
            if not isinstance(loaded, dict):
                raise GeometryError('geometry file %s must hold a mapping of parameter names, '
                                    'got %s' % (path, type(loaded).__name__))
            params.update(loaded)
        params.update(overrides)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise GeometryError('unknown geometry parameter(s) %s; allowed: %s'
                                % (', '.join(unknown), ', '.join(sorted(known))))
        return cls(**params)

    def as_dict(self):
        """Return the parameters as a plain dict (YAML-ready)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    # ------------------------------------------------------------------------------- derived
    @property
    def ei(self):
        """Bending stiffness EI of the arm [N m^2]."""
        if self.bending_stiffness is not None:
            return float(self.bending_stiffness)
        return 6 * self.rack_youngs_modulus * math.pi * self.rack_core_diameter ** 4 / 64

    @property
    def rack_area(self):
        """Cross-section area of one rack core [m^2]."""
        return math.pi * self.rack_core_diameter ** 2 / 4

    @property
    def encoder_step(self):
        """Rack travel of one encoder count [m]: 2 pi r_pinion / counts."""
        return 2 * math.pi * self.pinion_radius / self.encoder_counts

    @property
    def max_curvature(self):
        """Largest allowed |u(s)| [1/m]: bend_limit / rho."""
        return self.bend_limit / self.rack_circumradius

    @property
    def parallel_offsets(self):
        """Body offsets P_i of the parallel racks, shape (3, 2) [m]."""
        return self._parallel

    @property
    def convergent_slopes(self):
        """Constant slope d' = (P_i - P_{i+1}) / Lam of each convergent rack, shape (3, 2) [1]."""
        return self._slope

    def convergent_offsets_at_guide(self, length):
        """Body offsets d_ci(0) = P_{i+1} + ((Lam - L) / Lam) (P_i - P_{i+1}), shape (..., 3, 2).

        Parameters
        ----------
        length : float or ndarray, shape (N,)
            Exposed length L [m].
        """
        if np.ndim(length) == 0:
            return self._proximal + (self.body_length - length) * self._slope
        retract = (self.body_length - np.asarray(length))[..., None, None]
        return self._proximal + retract * self._slope

    def rack_offsets_at_guide(self, length):
        """Body offsets d_j(0) of all six racks at the guide (s = 0), shape (..., 6, 2) [m]."""
        conv = self.convergent_offsets_at_guide(length)
        return np.concatenate([np.broadcast_to(self._parallel, conv.shape), conv], axis=-2)

    def rack_length_range(self):
        """Range (6, 2) [m] of each rack's length over every valid configuration.

        |u x d| <= rho |u| <= bend_limit (every rack hole lies within rho of the backbone), so
        w = 1 + u x d lies in [1 - bend_limit, 1 + bend_limit] and each rack length
        l_j = int sqrt(w^2 + |d_j'|^2) ds in [L_min (1 - bl), L_max sqrt((1 + bl)^2 + |d_j'|^2)].
        """
        e2 = np.sum(self._slopes6 ** 2, axis=1)
        low = np.full(6, self.length_min * (1 - self.bend_limit))
        high = self.length_max * np.sqrt((1 + self.bend_limit) ** 2 + e2)
        return np.stack([low, high], axis=1)

    def rack_position_bounds(self):
        """Plausible rack positions [low, high] [m]: :meth:`rack_length_range` widened.

        The margin ``RACK_BOUND_MARGIN`` is far above quantisation, noise and rack strain: this
        keeps absurd values (1e300) out of the solvers; the limit check is the configuration
        estimate's.
        """
        span = self.rack_length_range()
        return span[:, 0].min() - RACK_BOUND_MARGIN, span[:, 1].max() + RACK_BOUND_MARGIN

    def rack_slopes(self):
        """Slopes d'_j of all six racks along s, shape (6, 2) (zero for parallel racks) [1]."""
        return self._slopes6

    def rack_paths(self, length, points, frames):
        """Where the six racks run along a sampled backbone, shape (6, K, 3) [m].

        Parameters
        ----------
        length : float
            Exposed length L [m]; the K samples are taken as evenly spaced over [0, L].
        points : array_like, shape (K, 3)
            Backbone positions [m].
        frames : array_like, shape (K, 3, 3)
            Body frames at those positions; a rack lies at offset d_j(s) in their (x, y) plane.
        """
        points = np.asarray(points, dtype=float)
        frames = np.asarray(frames, dtype=float)
        s = np.linspace(0.0, float(length), len(points))
        offsets = (self.rack_offsets_at_guide(length)[:, None, :]
                   + self._slopes6[:, None, :] * s[None, :, None])          # (6, K, 2)
        return points[None] + np.einsum('kij,rkj->rki', frames[:, :, :2], offsets)
