"""Rotations: skew matrices, a stable exponential map, quaternions. Vectorised over leading axes."""

import math

import numpy as np

# The one small-angle policy of the library (every rotation and shape formula uses these):
# - sin(phi)/phi and (1 - cos phi)/phi^2 = 0.5 sinc(phi/2)^2 have no cancellation: evaluated as
#   written they are accurate to a few ulps for every phi, so there is no cut-off; phi = 0 (and
#   below 1e-300, where sin(phi) == phi in doubles) gives the limit exactly.
# - (phi - sin phi)/phi^3 and (phi cos phi - sin phi)/phi^3 cancel (about 3e-12 relative at
#   2e-2 rad, worse below): below SERIES_BELOW [rad] their Taylor series to phi^6 replace them
#   (truncation error there below 1e-20 relative).
SERIES_BELOW = 2e-2
_TINY = 1e-300


def hat(v):
    """Skew matrix [v]x of vectors, shape (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    k = np.zeros(v.shape + (3,))
    k[..., 0, 1], k[..., 0, 2] = -v[..., 2], v[..., 1]
    k[..., 1, 0], k[..., 1, 2] = v[..., 2], -v[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -v[..., 1], v[..., 0]
    return k


def sinc(phi):
    """sin(phi) / phi of an array, 1 at 0 (no cut-off: see the policy above)."""
    safe = np.maximum(np.abs(np.asarray(phi, dtype=float)), _TINY)
    return np.sin(safe) / safe


def sinc_scalar(phi):
    """sin(phi) / phi of one float, 1 at 0 (the same policy as :func:`sinc`)."""
    phi = abs(phi)
    return math.sin(phi) / phi if phi > _TINY else 1.0


def rodrigues_coefficients(phi):
    """(sin phi / phi, (1 - cos phi) / phi^2) of one angle phi >= 0 [rad] (the policy above).

    exp([w]x) = I + a [w]x + b [w]x^2 with phi = |w|; written out (not through
    :func:`sinc_scalar`) because the float paths call it per integration step.
    """
    if phi <= _TINY:
        return 1.0, 0.5
    half = math.sin(0.5 * phi) / (0.5 * phi)
    return math.sin(phi) / phi, 0.5 * half * half


def one_minus_cos_over_sq(phi):
    """(1 - cos phi) / phi^2, stable at 0 (limit 1/2)."""
    half = sinc(np.asarray(phi, dtype=float) / 2)
    return 0.5 * half * half


def phi_minus_sin_over_cube(phi):
    """(phi - sin phi) / phi^3, stable at 0 (limit 1/6)."""
    phi = np.asarray(phi, dtype=float)
    p2 = phi * phi
    series = 1 / 6 - p2 / 120 + p2 * p2 / 5040 - p2 ** 3 / 362880
    with np.errstate(divide='ignore', invalid='ignore'):
        closed = (phi - np.sin(phi)) / (p2 * phi)
    return np.where(np.abs(phi) < SERIES_BELOW, series, closed)


def sinc_derivative_over_phi(phi):
    """(d/dphi sinc(phi)) / phi = (phi cos phi - sin phi) / phi^3, stable at 0 (limit -1/3)."""
    phi = np.asarray(phi, dtype=float)
    p2 = phi * phi
    series = -1 / 3 + p2 / 30 - p2 * p2 / 840 + p2 ** 3 / 45360
    with np.errstate(divide='ignore', invalid='ignore'):
        closed = (phi * np.cos(phi) - np.sin(phi)) / (p2 * phi)
    return np.where(np.abs(phi) < SERIES_BELOW, series, closed)


def exp_so3(omega):
    """Rotation matrices exp([omega]x), shape (..., 3) -> (..., 3, 3); smooth through 0.

    Rodrigues in the form cos(phi) I + sinc(phi) [w]x + (1 - cos phi) / phi^2 w w^T.
    """
    omega = np.asarray(omega, dtype=float)
    wx, wy, wz = omega[..., 0], omega[..., 1], omega[..., 2]
    phi = np.sqrt(wx * wx + wy * wy + wz * wz)
    a, b = sinc(phi), one_minus_cos_over_sq(phi)
    c = np.cos(phi)
    bx, by = b * wx, b * wy
    axx, ayy, azz = a * wx, a * wy, a * wz
    bxy, bxz, byz = bx * wy, bx * wz, by * wz
    rot = np.empty(omega.shape + (3,))
    rot[..., 0, 0], rot[..., 0, 1], rot[..., 0, 2] = c + bx * wx, bxy - azz, bxz + ayy
    rot[..., 1, 0], rot[..., 1, 1], rot[..., 1, 2] = bxy + azz, c + by * wy, byz - axx
    rot[..., 2, 0], rot[..., 2, 1], rot[..., 2, 2] = bxz - ayy, byz + axx, c + b * wz * wz
    return rot


def _identity_plus(k1, k2, wx, wy, wz):
    """I + k1 [w]x + k2 [w]x^2 for one vector w given as three floats; a (3, 3) array."""
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    return np.array([
        [1 - k2 * (yy + zz), k2 * xy - k1 * wz, k2 * xz + k1 * wy],
        [k2 * xy + k1 * wz, 1 - k2 * (xx + zz), k2 * yz - k1 * wx],
        [k2 * xz - k1 * wy, k2 * yz + k1 * wx, 1 - k2 * (xx + yy)]])


def exp_so3_single(wx, wy, wz):
    """exp([w]x) of one rotation vector given as three floats; a (3, 3) array (pure math)."""
    return _identity_plus(*rodrigues_coefficients(math.sqrt(wx * wx + wy * wy + wz * wz)),
                          wx, wy, wz)


def left_jacobian_so3(omega):
    """Left Jacobian J_l(omega): d(exp) maps d omega to the spatial rotation change, (..., 3, 3)."""
    omega = np.asarray(omega, dtype=float)
    phi = np.linalg.norm(omega, axis=-1)[..., None, None]
    k = hat(omega)
    return np.eye(3) + one_minus_cos_over_sq(phi) * k + phi_minus_sin_over_cube(phi) * (k @ k)


def left_jacobian_single(wx, wy, wz):
    """J_l of one rotation vector given as three floats; a (3, 3) array (pure math)."""
    phi = math.sqrt(wx * wx + wy * wy + wz * wz)
    _, b = rodrigues_coefficients(phi)
    if phi < SERIES_BELOW:
        p2 = phi * phi
        c = 1 / 6 - p2 / 120 + p2 * p2 / 5040 - p2 ** 3 / 362880
    else:
        c = (phi - math.sin(phi)) / phi ** 3
    return _identity_plus(b, c, wx, wy, wz)


def log_so3(rot):
    """Rotation vector of a rotation matrix, shape (3, 3) -> (3,); angle in [0, pi]."""
    rot = np.asarray(rot, dtype=float)
    cos_angle = np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos_angle)
    axis_times_sin = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0],
                               rot[1, 0] - rot[0, 1]]) / 2
    if angle < 1e-6:
        return axis_times_sin
    if angle > np.pi - 1e-6:
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        sym = (rot + np.eye(3)) / 2
        axis = sym[:, np.argmax(np.diag(sym))]
        return angle * axis / np.linalg.norm(axis)
    return angle / np.sin(angle) * axis_times_sin


def rotation_angle_between(rot_a, rot_b):
    """Angle of rot_a^T rot_b [rad]."""
    return float(np.linalg.norm(log_so3(np.asarray(rot_a).T @ np.asarray(rot_b))))


def quaternion_from_matrix(rot):
    """Return the unit quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    rot = np.asarray(rot, dtype=float)
    trace = np.trace(rot)
    if trace > 0:
        s = 2 * np.sqrt(trace + 1)
        q = [(rot[2, 1] - rot[1, 2]) / s, (rot[0, 2] - rot[2, 0]) / s,
             (rot[1, 0] - rot[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(rot)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * np.sqrt(1 + rot[i, i] - rot[j, j] - rot[k, k])
        q = [0.0, 0.0, 0.0, (rot[k, j] - rot[j, k]) / s]
        q[i] = s / 4
        q[j] = (rot[j, i] + rot[i, j]) / s
        q[k] = (rot[k, i] + rot[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def matrix_from_quaternion(x, y, z, w):
    """Return the rotation matrix (3, 3) of the unit quaternion (x, y, z, w)."""
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quaternion_aligning_z(direction):
    """Return the unit quaternion (x, y, z, w) of the shortest rotation taking +z to a unit vector.

    Opposite to +z (no unique shortest rotation) it is the half turn about x.
    """
    dx, dy, dz = (float(v) for v in direction)
    across = math.hypot(dx, dy)                     # |z x d|, the sine of the angle
    if across < 1e-12:
        return (0.0, 0.0, 0.0, 1.0) if dz > 0 else (1.0, 0.0, 0.0, 0.0)
    half = math.atan2(across, dz) / 2
    k = math.sin(half) / across                     # the axis z x d = (-dy, dx, 0), scaled
    return (-dy * k, dx * k, 0.0, math.cos(half))
