"""Rotations: skew matrices, a stable exponential map, quaternions. Vectorised over leading axes."""

import numpy as np

_SMALL = 2e-2  # below this angle [rad] the closed forms lose digits: use their Taylor series


def hat(v):
    """Skew matrix [v]x of vectors, shape (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack([
        np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
        np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
        np.stack([-v[..., 1], v[..., 0], z], axis=-1)], axis=-2)


def sinc(phi):
    """sin(phi) / phi, 1 at 0."""
    return np.sinc(phi / np.pi)


def one_minus_cos_over_sq(phi):
    """(1 - cos phi) / phi^2, stable at 0 (limit 1/2)."""
    return 0.5 * np.sinc(phi / (2 * np.pi)) ** 2


def phi_minus_sin_over_cube(phi):
    """(phi - sin phi) / phi^3, stable at 0 (limit 1/6)."""
    phi = np.asarray(phi, dtype=float)
    p2 = phi * phi
    series = 1 / 6 - p2 / 120 + p2 * p2 / 5040 - p2 ** 3 / 362880
    with np.errstate(divide='ignore', invalid='ignore'):
        closed = (phi - np.sin(phi)) / (p2 * phi)
    return np.where(np.abs(phi) < _SMALL, series, closed)


def sinc_derivative_over_phi(phi):
    """(d/dphi sinc(phi)) / phi = (phi cos phi - sin phi) / phi^3, stable at 0 (limit -1/3)."""
    phi = np.asarray(phi, dtype=float)
    p2 = phi * phi
    series = -1 / 3 + p2 / 30 - p2 * p2 / 840 + p2 ** 3 / 45360
    with np.errstate(divide='ignore', invalid='ignore'):
        closed = (phi * np.cos(phi) - np.sin(phi)) / (p2 * phi)
    return np.where(np.abs(phi) < _SMALL, series, closed)


def exp_so3(omega):
    """Rotation matrices exp([omega]x), shape (..., 3) -> (..., 3, 3); smooth through 0."""
    omega = np.asarray(omega, dtype=float)
    phi = np.linalg.norm(omega, axis=-1)[..., None, None]
    k = hat(omega)
    return np.eye(3) + sinc(phi) * k + one_minus_cos_over_sq(phi) * (k @ k)


def left_jacobian_so3(omega):
    """Left Jacobian J_l(omega): d(exp) maps d omega to the spatial rotation change, (..., 3, 3)."""
    omega = np.asarray(omega, dtype=float)
    phi = np.linalg.norm(omega, axis=-1)[..., None, None]
    k = hat(omega)
    return np.eye(3) + one_minus_cos_over_sq(phi) * k + phi_minus_sin_over_cube(phi) * (k @ k)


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
    """Unit quaternion (x, y, z, w) of a rotation matrix, w >= 0."""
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
