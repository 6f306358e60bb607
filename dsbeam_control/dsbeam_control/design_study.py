"""``dsbeam design``: the stiffness of one disk-resolved design, and sweeps of designs on Dask.

One design (a YAML mapping of :mod:`.kinematics.disk_design`) gives the in-plane (y) stiffness
at the tip and at the centre (s = L / 2), their ratio (the paper measured about 12; a cantilever
gives 1/8), the softest mode of the disks, the smallest bay buckling factor and the rod
tensions. With ideal holes the stiffness is the tangent one; with clearance it is the secant
one under ``probe_force`` (the play makes it depend on the load).

A sweep file holds ``base`` (a design) and ``sweep``: for each parameter a list of values or
``{from, to, count, scale: linear|log}``; every combination is one design. Each result is one
JSON line carrying its design's index and key; a sweep whose output file already holds some
results computes only the others (resumable), and the finished file is in design order, so a
sweep gives the same file serially and on any cluster.
"""

import hashlib
import itertools
import json
import math
import os
import sys
import time

import numpy as np

from .kinematics.disk_design import DesignError, DiskDesign
from .kinematics.disk_spatial import disk_model
from .kinematics.loads import PointLoad, StaticsError
from .kinematics.validation import KinematicsError
from .safe_input import InputError, load_yaml, read_text

DEFAULT_PROBE_FORCE = 0.1     # [N] the secant stiffness' load where holes have clearance
PAPER_RATIO = 2.13 / 0.18     # the paper's measured tip / centre stiffness
CANTILEVER_RATIO = 1 / 8
SWEEP_KEYS = {'base', 'sweep', 'probe_force'}


class StudyError(ValueError):
    """A design or sweep file that cannot be used; the message says why."""


# ---------------------------------------------------------------------------------- one design
def evaluate(mapping, probe_force=DEFAULT_PROBE_FORCE):
    """The stiffness figures of one design mapping (a dict of plain numbers and lists).

    Returns
    -------
    dict
        tip_stiffness, centre_stiffness [N/m], ratio, stiffness ('tangent' or 'secant'),
        softest_mode_stiffness [N/m] and softest_mode_peak_s [m] (where that mode moves most),
        bay_buckling_factor (None: no rod compressed), tensions [N], disk_count, disk_pitch [m],
        statics ('planar' or '3d'); with 3D also why_3d, out_of_plane_tip_stiffness and
        out_of_plane_centre_stiffness [N/m] (along x, tangent), out_of_plane_ratio and
        twist_stiffness [N m/rad] at the tip (None: torsionally rigid joints).

    Raises
    ------
    DesignError, KinematicsError
        For a bad design; :class:`StaticsError` when it has no converged equilibrium.
    """
    design = DiskDesign.from_mapping(mapping)
    model, why_3d = disk_model(design)
    rest = model.solve()
    length = design.length
    lu = model.tangent(rest)
    if design.hole_clearance > 0:
        tip, centre = (_secant(model, rest, s, probe_force) for s in (length, length / 2))
        kind = 'secant'
    else:
        lateral = [1.0, 0.0] if why_3d is None else [0.0, 1.0, 0.0]
        tip, centre = (model.stiffness(rest, s, lateral, lu) for s in (length, length / 2))
        kind = 'tangent'
    mode_stiffness, shape = model.softest_modes(rest, 1, lu)[0]
    if shape.ndim == 2:
        shape = np.linalg.norm(shape, axis=1)       # 3D: how far each station moves
    buckling = float(np.min(model.bay_buckling(rest)))
    out = {'tip_stiffness': tip, 'centre_stiffness': centre, 'ratio': tip / centre,
            'stiffness': kind, 'softest_mode_stiffness': mode_stiffness,
            'softest_mode_peak_s': float(model.s[1:][np.argmax(np.abs(shape))]),
            'bay_buckling_factor': None if math.isinf(buckling) else buckling,
            'tensions': [float(t) for t in rest.tensions], 'disk_count': design.disk_count,
            'disk_pitch': design.disk_pitch, 'statics': 'planar' if why_3d is None else '3d'}
    if why_3d is not None:
        tip6 = model.tip_compliance(rest, lu)
        out['why_3d'] = why_3d
        out['out_of_plane_tip_stiffness'] = 1.0 / tip6[0, 0]
        out['out_of_plane_centre_stiffness'] = model.stiffness(rest, length / 2,
                                                               [1.0, 0.0, 0.0], lu)
        out['out_of_plane_ratio'] = (out['out_of_plane_tip_stiffness']
                                     / out['out_of_plane_centre_stiffness'])
        out['twist_stiffness'] = (None if design.joint_torsion_stiffness is None
                                  else 1.0 / tip6[5, 5])
    return out


def _secant(model, rest, s, force):
    """Force over the in-plane displacement of the point at s under ``force`` [N] there."""
    loaded = model.solve([PointLoad(s, np.array([0.0, force, 0.0]))], initial=rest)
    moved = (np.interp(s, loaded.s, loaded.positions[:, 1])
             - np.interp(s, rest.s, rest.positions[:, 1]))
    return math.inf if moved <= 0 else force / moved


def evaluate_line(index, key, mapping, probe_force):
    """One result line (a dict) for a design: its figures, or the reason it has none."""
    out = {'index': index, 'key': key, 'design': mapping}
    try:
        out.update(evaluate(mapping, probe_force))
    except (StaticsError, KinematicsError) as exc:
        out['error'] = str(exc)
    except (RuntimeError, np.linalg.LinAlgError, FloatingPointError) as exc:
        # A numerical failure of one design is that design's result, not the sweep's end.
        out['error'] = 'numerical failure: %s: %s' % (type(exc).__name__, exc)
    return out


def evaluate_chunk(items, probe_force):
    """Result lines of several (index, key, mapping) at once: one Dask task."""
    return [evaluate_line(i, key, mapping, probe_force) for i, key, mapping in items]


# ----------------------------------------------------------------------------------- sweeps
def load_study(path):
    """Read a design or sweep YAML file: (designs [(index, key, mapping)], probe_force, swept).

    ``swept``: the names of the swept parameters (empty for a single design).
    """
    try:
        data = load_yaml(read_text(path, 'design file'), path)
    except InputError as exc:
        raise StudyError(str(exc)) from None
    if not isinstance(data, dict):
        raise StudyError('%s must hold a mapping (a design, or base and sweep)' % path)
    if 'sweep' not in data:
        probe = _probe(data.pop('probe_force', DEFAULT_PROBE_FORCE))
        _check_design(data, path)
        return [(0, design_key(data, probe), data)], probe, []
    unknown = sorted(set(data) - SWEEP_KEYS)
    if unknown:
        raise StudyError('%s: unknown sweep key(s) %s; a sweep file has %s'
                         % (path, ', '.join(unknown), ', '.join(sorted(SWEEP_KEYS))))
    base = data.get('base', {}) or {}
    sweep = data['sweep']
    if not isinstance(base, dict) or not isinstance(sweep, dict) or not sweep:
        raise StudyError('%s: base must be a design mapping and sweep a non-empty mapping of '
                         'parameter -> values' % path)
    probe = _probe(data.get('probe_force', DEFAULT_PROBE_FORCE))
    names = list(sweep)
    axes = [_values(name, sweep[name]) for name in names]
    count = math.prod(len(a) for a in axes)
    if count > 1_000_000:
        raise StudyError('%s: the sweep has %d designs; at most 1000000 are allowed'
                         % (path, count))
    designs = []
    for index, combo in enumerate(itertools.product(*axes)):
        mapping = {**base, **dict(zip(names, combo, strict=True))}
        designs.append((index, design_key(mapping, probe), mapping))
    _check_design(designs[0][2], path)
    return designs, probe, names


def _probe(value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and 0 < value <= 1e4):
        raise StudyError('probe_force must be a number in (0, 10000] N, got %r' % (value,))
    return float(value)


def _values(name, spec):
    if isinstance(spec, list) and spec:
        return spec
    if isinstance(spec, dict):
        unknown = sorted(set(spec) - {'from', 'to', 'count', 'scale'})
        if unknown or not {'from', 'to', 'count'} <= set(spec):
            raise StudyError('sweep %s: give a list of values or {from, to, count, scale}, '
                             'got %r' % (name, spec))
        low, high, count = spec['from'], spec['to'], spec['count']
        scale = spec.get('scale', 'linear')
        if scale not in ('linear', 'log'):
            raise StudyError('sweep %s: scale must be linear or log, got %r' % (name, scale))
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 10000:
            raise StudyError('sweep %s: count must be an integer in [1, 10000], got %r'
                             % (name, count))
        numbers = [v for v in (low, high) if isinstance(v, (int, float))
                   and not isinstance(v, bool) and math.isfinite(v)]
        if len(numbers) != 2 or (scale == 'log' and min(numbers) <= 0):
            raise StudyError('sweep %s: from and to must be finite numbers (positive for log), '
                             'got %r and %r' % (name, low, high))
        grid = (np.geomspace(low, high, count) if scale == 'log'
                else np.linspace(low, high, count))
        if name in ('disk_count', 'bay_elements'):
            return sorted({int(round(v)) for v in grid})
        return [float(v) for v in grid]
    raise StudyError('sweep %s: give a non-empty list of values or {from, to, count, scale}, '
                     'got %r' % (name, spec))


def _check_design(mapping, path):
    try:
        DiskDesign.from_mapping(mapping)
    except DesignError as exc:
        raise StudyError('%s: %s' % (path, exc)) from None


def design_key(mapping, probe_force):
    """A stable key of a design and its probe force (16 hex digits)."""
    text = json.dumps({'design': mapping, 'probe_force': probe_force}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def finished(path, designs):
    """{key: line} of the results already in ``path`` that belong to ``designs``."""
    keys = {key for _, key, _ in designs}
    done = {}
    if not os.path.exists(path):
        return done
    with open(path) as stream:
        for number, text in enumerate(stream, 1):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
            except json.JSONDecodeError:
                continue          # a line cut by a killed run: computed again
            key = line.get('key') if isinstance(line, dict) else None
            if key not in keys:
                raise StudyError('%s line %d holds a result of another sweep (key %r): give '
                                 'another output file' % (path, number, key))
            done[key] = line
    return done


def run_sweep(designs, probe_force, out_path, scheduler=None, workers=None, serial=False,
              progress=None, chunk=8):
    """Compute every design not yet in ``out_path``; leave the file complete, in design order.

    Parameters
    ----------
    scheduler : str, optional
        The address of a running Dask scheduler (``tcp://host:port``); default: a local cluster
        of ``workers`` processes on this machine (loopback only).
    serial : bool
        Compute here, without Dask (the reference the cluster's results equal).
    progress : callable(done, total), optional

    Returns
    -------
    (computed, reused): how many designs were computed now and how many were already there.
    """
    done = finished(out_path, designs)
    todo = [d for d in designs if d[1] not in done]
    total = len(designs)
    report = progress or (lambda n, t: None)
    report(len(done), total)
    with open(out_path, 'a') as out:
        def take(lines):
            for line in lines:
                done[line['key']] = line
                out.write(json.dumps(line) + '\n')
            out.flush()
            report(len(done), total)
        if serial or not todo:
            for index, key, mapping in todo:
                take([evaluate_line(index, key, mapping, probe_force)])
        else:
            _on_dask(todo, probe_force, scheduler, workers, chunk, take)
    ordered = [done[key] for _, key, _ in designs]
    temporary = out_path + '.sorting'
    with open(temporary, 'w') as out:
        for line in ordered:
            out.write(json.dumps(line) + '\n')
    os.replace(temporary, out_path)
    return len(todo), total - len(todo)


def _on_dask(todo, probe_force, scheduler, workers, chunk, take):
    import logging

    from distributed import Client, LocalCluster, as_completed
    chunks = [todo[i:i + chunk] for i in range(0, len(todo), chunk)]
    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, host='127.0.0.1', dashboard_address=None,
                               silence_logs=logging.ERROR)
    try:
        with Client(cluster if cluster is not None else scheduler, timeout=30) as client:
            futures = client.map(evaluate_chunk, chunks, probe_force=probe_force, pure=False)
            for future in as_completed(futures):
                take(future.result())
    finally:
        if cluster is not None:
            cluster.close()


class Progress:
    """Progress of a sweep on a stream: one updated line on a terminal, else every tenth."""

    def __init__(self, stream=sys.stderr, label='design sweep'):
        self.stream, self.label = stream, label
        self.start = time.monotonic()
        self.shown = -1
        self.tty = hasattr(stream, 'isatty') and stream.isatty()

    def __call__(self, done, total):
        """Show ``done`` of ``total``."""
        tenth = done * 10 // max(total, 1)
        if not self.tty and tenth == self.shown and done != total:
            return
        self.shown = tenth
        text = '%s: %d/%d designs (%d%%), %.1f s' % (
            self.label, done, total, 100 * done // max(total, 1), time.monotonic() - self.start)
        self.stream.write(('\r' + text) if self.tty else text + '\n')
        if self.tty and done == total:
            self.stream.write('\n')
        self.stream.flush()


# ------------------------------------------------------------------------------------ plots
# What a panel of --plot puts on its axis for a swept parameter: the dimensionless group the
# study found (offset and clearance over the rod diameter), else the parameter itself.
_AXES = {
    'hole_clearance': ('clearance / rod diameter',
                       lambda d, m: d.hole_clearance / d.rod_diameter),
    'rod_offset': ('offset / rod diameter', lambda d, m: _offset(d, m) / d.rod_diameter),
    'rack_circumradius': ('offset / rod diameter', lambda d, m: _offset(d, m) / d.rod_diameter),
    'rod_diameter': ('offset / rod diameter', lambda d, m: _offset(d, m) / d.rod_diameter),
    'disk_pitch': ('exposed disks N', lambda d, m: d.disk_count),
    'joint_torsion_stiffness': ('joint torsional stiffness [N m/rad] (rigid: not drawn)',
                                lambda d, m: d.joint_torsion_stiffness),
}


def _offset(design, mapping):
    """The study's offset [m]: the prototype's a0, the triangle's 2 rho, else the rods' spread.

    The spread of a layout given as a list: the largest distance between two rods in the
    bending plane (y) at the guide.
    """
    layout = mapping.get('layout', 'triangle')
    if layout == 'prototype':
        return mapping.get('rod_offset', 0.01)
    if layout == 'triangle':
        return 2 * mapping.get('rack_circumradius', 0.012)
    y = design.offsets([0.0])[:, 0, 1]
    return float(np.max(y) - np.min(y))


def plot_sweep(path, swept, png):
    """Ratio against each swept parameter (one panel each), the paper's 12 and the 1/8 drawn.

    Offsets and clearance are drawn over the rod diameter, the pitch as the disk count, as
    the study found the ratio to depend on them.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    with open(path) as stream:
        lines = [json.loads(t) for t in stream if t.strip()]
    good = [ln for ln in lines if 'ratio' in ln]
    if not good:
        raise StudyError('%s holds no solved design to plot' % path)
    fig, axes = plt.subplots(1, len(swept), figsize=(4.2 * len(swept), 3.6), squeeze=False)
    for ax, name in zip(axes[0], swept, strict=True):
        label, of = _AXES.get(name, (name, lambda d, m, name=name: m[name]))
        # A value of None (the torsionally rigid joints) has no place on the axis.
        placed = [(of(DiskDesign.from_mapping(ln['design']), ln['design']), ln) for ln in good
                  if ln['design'].get(name) is not None]
        ax.scatter([x for x, _ in placed], [ln['ratio'] for _, ln in placed], s=12,
                   label='in the plane (y)')
        across = [(x, ln) for x, ln in placed if 'out_of_plane_ratio' in ln]
        if across:
            ax.scatter([x for x, _ in across], [ln['out_of_plane_ratio'] for _, ln in across],
                       s=12, marker='x', label='across it (x, 3D)')
        if name == 'joint_torsion_stiffness':
            ax.set_xscale('log')
        ax.axhline(PAPER_RATIO, color='tab:red', ls='--', label='paper, measured (%.1f)'
                   % PAPER_RATIO)
        ax.axhline(CANTILEVER_RATIO, color='tab:gray', ls=':', label='cantilever (1/8)')
        ax.set_yscale('log')
        ax.set_xlabel(label)
        ax.set_ylabel('tip / centre stiffness')
        ax.grid(True, which='both', alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def design_command(args):
    """``dsbeam design FILE``: one design's figures on stdout, or a sweep into --out."""
    problem = _option_problem(args)
    if problem:
        print('dsbeam design: %s' % problem, file=sys.stderr)
        return 2
    try:
        designs, probe, swept = load_study(args.file)
        if not swept:
            if args.out or args.plot:
                raise StudyError('--out and --plot are for a sweep file (base and sweep); this '
                                 'is one design: its figures go to stdout')
            line = evaluate_line(*designs[0], probe)
            print(json.dumps(line))
            return 0 if 'error' not in line else 1
        if not args.out:
            raise StudyError('a sweep needs --out JSONL (the results, resumed if it exists)')
        computed, reused = run_sweep(designs, probe, args.out, scheduler=args.scheduler,
                                     workers=args.workers, serial=args.serial,
                                     progress=Progress())
        if args.plot:
            plot_sweep(args.out, swept, args.plot)
    except (StudyError, OSError) as exc:
        print('dsbeam design: %s' % exc, file=sys.stderr)
        return 2
    print('dsbeam design: %d designs computed, %d already in %s%s'
          % (computed, reused, args.out, ', plot %s' % args.plot if args.plot else ''),
          file=sys.stderr)
    return 0


def _option_problem(args):
    if args.serial and args.scheduler:
        return '--serial and --scheduler exclude each other'
    if args.workers is not None and not 1 <= args.workers <= 256:
        return '--workers must be in [1, 256], got %d' % args.workers
    if args.workers is not None and (args.serial or args.scheduler):
        return '--workers is for the local cluster (not with --serial or --scheduler)'
    return ''


__all__ = ['CANTILEVER_RATIO', 'DEFAULT_PROBE_FORCE', 'PAPER_RATIO', 'Progress', 'StudyError',
           'design_command', 'design_key', 'evaluate', 'evaluate_line', 'finished',
           'load_study', 'plot_sweep', 'run_sweep']
