"""Kinematics report of an arm: what the model says at a few telling configurations."""

import numpy as np

from .kinematics import configuration_from_racks, encoder_sensitivity, solve_ik


def showcase_configurations(geometry):
    """Named configurations across the workspace: straight, extremes of L, strongest bends."""
    kmax = geometry.max_curvature
    mid = (geometry.length_min + geometry.length_max) / 2
    lmax = geometry.length_max
    return [
        ('straight, fully retracted', [geometry.length_min, 0, 0, 0, 0]),
        ('straight, fully extended', [lmax, 0, 0, 0, 0]),
        ('constant bend towards +x, mid length', [mid, 0, 0.5 * kmax, 0, 0]),
        ('strongest constant bend, extended', [lmax, 0, kmax, 0, 0]),
        ('S-bend in the y-z plane', [lmax, -kmax, 0, 2 * kmax / lmax, 0]),
        ('3D: curvature turning its direction', [lmax, 0.5 * kmax, 0, -0.5 * kmax / lmax,
                                                 kmax / lmax]),
    ]


def kinematics_report(geometry, tier):
    """Return a text report: rack lengths, tip pose, round trips and encoder sensitivity."""
    lines = ['dsbeam kinematics report (tier %s: %s)' % (tier.name, tier.description),
             'arm: rho %.4g m, body %.3g m, L in [%.3g, %.3g] m, bend limit rho|u| <= %.3g, '
             'encoder step %.3g um, EI %.4g N m^2' % (
                 geometry.rack_circumradius, geometry.body_length, geometry.length_min,
                 geometry.length_max, geometry.bend_limit, geometry.encoder_step * 1e6,
                 geometry.ei), '']
    for name, x in showcase_configurations(geometry):
        x = np.array(x, dtype=float)
        q = tier.rack_lengths(geometry, x)
        p, rot = tier.tip_pose(geometry, x)
        est = configuration_from_racks(geometry, q)
        ik = solve_ik(geometry, p, rot[:, 2], tier=tier)
        pos_sens, ang_sens = encoder_sensitivity(geometry, x, tier.tip_jacobian(geometry, x))
        lines += [
            '%s: L = %.3f m, a = [%.2f, %.2f] 1/m, b = [%.2f, %.2f] 1/m^2' % (name, *x),
            '  racks [mm]      %s' % ' '.join('%8.3f' % (v * 1e3) for v in q),
            '  tip [mm]        %s   direction %s' % (
                ' '.join('%8.3f' % (v * 1e3) for v in p),
                ' '.join('%6.3f' % v for v in rot[:, 2])),
            '  racks -> config error %.2e, residual %.1e m; IK from the tip: %s, %.1e m, %.1e rad'
            % (np.max(np.abs(est.x - x)), est.residual, 'converged' if ik.converged else 'FAILED',
               ik.position_error, ik.direction_error),
            '  one encoder count moves the tip by up to %.1f um and %.1e rad (worst rack)'
            % (pos_sens.max() * 1e6, ang_sens.max()), '']
    return '\n'.join(lines)
