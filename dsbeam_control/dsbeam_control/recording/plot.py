"""``dsbeam bag plot DIR``: one PNG of a recorded run.

Four panels from the arm's topics in the bag (the namespace's ``joint_states``,
``rack_command`` and ``controller/arm_state``, else ``sim_node/arm_state``): rack positions
against their commands, the tracking error (measured racks against the command interpolated at
their stamps), the tip path in two views, and the histogram of the command stream's periods.
Times are the messages' header stamps; lengths in mm.
"""

from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader

from .bag import BagError
from .types import typestore

TIP_SOURCES = ('controller/arm_state', 'sim_node/arm_state')   # the first one present


def _stamp(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def read_run(path, namespace='/'):
    """Arrays of one run: {'joints': (t, q), 'commands': (t, q), 'tip': (t, p)} [s, m].

    Raises ``BagError`` when the bag has no ``joint_states`` or ``rack_command`` there.
    """
    prefix = namespace.rstrip('/') + '/'
    store = typestore()
    series = {key: ([], []) for key in ('joints', 'commands', 'tip')}
    with Reader(path) as reader:
        topics = {c.topic for c in reader.connections}
        names = {prefix + 'joint_states': 'joints', prefix + 'rack_command': 'commands'}
        missing = sorted(n for n in names if n not in topics)
        if missing:
            raise BagError('%s: no %s in the bag (topics: %s)' % (
                path, ', '.join(missing), ', '.join(sorted(topics))))
        tip = next((prefix + n for n in TIP_SOURCES if prefix + n in topics), None)
        if tip is not None:
            names[tip] = 'tip'
        connections = [c for c in reader.connections if c.topic in names]
        for connection, _, data in reader.messages(connections=connections):
            msg = store.deserialize_cdr(data, connection.msgtype)
            key = names[connection.topic]
            times, values = series[key]
            times.append(_stamp(msg))
            if key == 'tip':
                p = msg.tip_pose.position
                values.append((p.x, p.y, p.z))
            else:
                values.append(np.asarray(msg.position, dtype=float)[:6])
    width = {'joints': 6, 'commands': 6, 'tip': 3}
    return {key: (np.asarray(t, dtype=float), np.asarray(v, dtype=float).reshape(
        len(v), width[key])) for key, (t, v) in series.items()}


def tracking_error(run):
    """(t, max over the racks of |measured - command at t|) [s, m], where commands exist."""
    (tj, qj), (tc, qc) = run['joints'], run['commands']
    inside = (tj >= tc[0]) & (tj <= tc[-1]) if len(tc) else np.zeros(len(tj), bool)
    t = tj[inside]
    command = np.column_stack([np.interp(t, tc, qc[:, k]) for k in range(qc.shape[1])])
    return t, np.max(np.abs(qj[inside] - command), axis=1)


def plot_run(path, out, namespace='/'):
    """Write the PNG ``out`` of the bag at ``path``; return a summary of what it shows."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    run = read_run(path, namespace)
    (tj, qj), (tc, qc), (tt, pt) = run['joints'], run['commands'], run['tip']
    if len(tj) < 2 or len(tc) < 2:
        raise BagError('%s: too few rack messages to plot (%d joint_states, %d rack_command)'
                       % (path, len(tj), len(tc)))
    t0 = min(tj[0], tc[0])
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    ax = axes[0, 0]
    for k in range(qj.shape[1]):
        line, = ax.plot(tc - t0, qc[:, k] * 1e3, '-', lw=1.0, label='command %d' % k)
        ax.plot(tj - t0, qj[:, k] * 1e3, '.', ms=1.5, color=line.get_color())
    ax.set(xlabel='t [s]', ylabel='rack position [mm]',
           title='racks: commands (lines) and measured (dots)')
    ax.legend(fontsize=6, ncol=2)
    te, error = tracking_error(run)
    ax = axes[0, 1]
    ax.plot(te - t0, error * 1e3, lw=0.8)
    ax.set(xlabel='t [s]', ylabel='max |measured - command| [mm]', title='tracking error')
    ax = axes[1, 0]
    if len(tt):
        ax.plot(pt[:, 0] * 1e3, pt[:, 2] * 1e3, '-', lw=1.0, label='x-z')
        ax.plot(pt[:, 1] * 1e3, pt[:, 2] * 1e3, '-', lw=1.0, label='y-z')
        ax.plot(pt[0, 0] * 1e3, pt[0, 2] * 1e3, 'k^', label='start (x-z)')
        ax.set_aspect('equal', adjustable='datalim')
        ax.legend(fontsize=7)
    ax.set(xlabel='x or y [mm]', ylabel='z [mm]', title='tip path (arm state)')
    periods = np.diff(tc) * 1e3
    ax = axes[1, 1]
    ax.hist(periods, bins=80, log=True)
    ax.set(xlabel='command period [ms]', ylabel='count',
           title='command stream: p50 %.3g ms, p99 %.3g ms, max %.3g ms' % (
               np.percentile(periods, 50), np.percentile(periods, 99), periods.max()))
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.suptitle(str(Path(path).name), fontsize=10)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return {'png': str(out), 'joint_states': int(len(tj)), 'rack_command': int(len(tc)),
            'tip_samples': int(len(tt)), 'max_tracking_error': float(error.max(initial=0.0)),
            'period_p50_ms': float(np.percentile(periods, 50)),
            'period_p99_ms': float(np.percentile(periods, 99))}
