"""``dsbeam design`` and ``dsbeam kin statics --physics disks``, through the console script."""

import json
import logging
import shutil
import subprocess

import numpy as np
import pytest
from dsbeam_control.design_study import evaluate, load_study, run_sweep

DSBEAM = shutil.which('dsbeam')
pytestmark = pytest.mark.skipif(DSBEAM is None, reason='run through ros2_ws/run test')

SWEEP = """
base: {layout: prototype, length: 0.3, body_length: 0.3, rod_offset: 0.01}
sweep:
  disk_count: [4, 8]
  rod_diameter: {from: 5.0e-4, to: 2.0e-3, count: 3, scale: log}
"""


def dsbeam(*argv, stdin=None, timeout=180):
    return subprocess.run([DSBEAM, *argv], input=stdin, capture_output=True, text=True,
                          timeout=timeout)


def lines_of(path):
    return [json.loads(t) for t in path.read_text().splitlines()]


def test_one_design_prints_its_figures(tmp_path):
    path = tmp_path / 'one.yaml'
    path.write_text('layout: prototype\nlength: 0.3\nbody_length: 0.3\ndisk_count: 10\n')
    proc = dsbeam('design', str(path))
    assert proc.returncode == 0, proc.stderr
    (line,) = [json.loads(t) for t in proc.stdout.splitlines()]
    assert line['ratio'] == pytest.approx(line['tip_stiffness'] / line['centre_stiffness'])
    assert line['stiffness'] == 'tangent' and line['disk_count'] == 10
    assert line['bay_buckling_factor'] is None         # nothing is compressed at rest


def test_a_sweep_on_the_local_cluster_equals_the_serial_run_and_resumes(tmp_path):
    sweep = tmp_path / 'sweep.yaml'
    sweep.write_text(SWEEP)
    serial, cluster = tmp_path / 'serial.jsonl', tmp_path / 'cluster.jsonl'
    proc = dsbeam('design', str(sweep), '--out', str(serial), '--serial')
    assert proc.returncode == 0, proc.stderr
    proc = dsbeam('design', str(sweep), '--out', str(cluster), '--workers', '2',
                  '--plot', str(tmp_path / 'ratio.png'))
    assert proc.returncode == 0, proc.stderr
    assert 'design sweep: 6/6 designs (100%)' in proc.stderr       # the progress
    assert cluster.read_text() == serial.read_text()               # the same file, in order
    assert [ln['index'] for ln in lines_of(cluster)] == list(range(6))
    assert (tmp_path / 'ratio.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # Resume: keep two finished designs and a line a killed run cut short.
    kept = serial.read_text().splitlines()
    partial = tmp_path / 'partial.jsonl'
    partial.write_text(kept[3] + '\n' + kept[1] + '\n' + kept[4][:40])
    proc = dsbeam('design', str(sweep), '--out', str(partial), '--serial')
    assert proc.returncode == 0, proc.stderr
    assert '4 designs computed, 2 already in' in proc.stderr
    assert partial.read_text() == serial.read_text()


def test_a_sweep_on_a_running_scheduler(tmp_path):
    from distributed import LocalCluster
    designs, probe, _ = load_study(_write(tmp_path / 's.yaml', SWEEP))
    serial = tmp_path / 'serial.jsonl'
    run_sweep(designs[:3], probe, str(serial), serial=True)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        remote = tmp_path / 'remote.jsonl'
        computed, reused = run_sweep(designs[:3], probe, str(remote),
                                     scheduler=cluster.scheduler_address)
    assert (computed, reused) == (3, 0)
    assert remote.read_text() == serial.read_text()


def _write(path, text):
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize('text, argv, message', [
    (SWEEP, ['--serial'], 'needs --out'),
    (SWEEP, ['--out', 'o.jsonl', '--serial', '--scheduler', 'tcp://127.0.0.1:1'],
     'exclude each other'),
    (SWEEP, ['--out', 'o.jsonl', '--workers', '0'], r'--workers must be in \[1, 256\]'),
    ('layout: prototype\n', ['--out', 'o.jsonl'], 'for a sweep file'),
    ('base: {}\nsweep: {disk_count: {from: 2, to: 9}}\n', ['--out', 'o.jsonl'],
     'from, to, count'),
    ('base: {}\nsweep: {rod_diameter: {from: 0, to: 1e-3, count: 3, scale: log}}\n',
     ['--out', 'o.jsonl'], 'positive for log'),
    ('base: {}\nsweep: {disk_count: []}\n', ['--out', 'o.jsonl'], 'non-empty list'),
    ('base: {}\nsweep: {disk_count: [4]}\nspeed: 3\n', ['--out', 'o.jsonl'],
     'unknown sweep key'),
    ('base: {disk_spacing: 3}\nsweep: {disk_count: [4]}\n', ['--out', 'o.jsonl'],
     'unknown design parameter'),
    ('layout: prototype\nprobe_force: -1\n', [], r'probe_force must be a number in \(0'),
    ('[1, 2]\n', [], 'must hold a mapping'),
])
def test_bad_design_files_and_options_are_refused_with_the_reason(tmp_path, text, argv,
                                                                   message):
    path = _write(tmp_path / 'bad.yaml', text)
    argv = [str(tmp_path / a) if a.endswith('.jsonl') else a for a in argv]
    proc = dsbeam('design', path, *argv)
    assert proc.returncode == 2
    assert proc.stderr.startswith('dsbeam design: '), proc.stderr
    assert __import__('re').search(message, proc.stderr), proc.stderr


def test_an_output_file_of_another_sweep_is_refused(tmp_path):
    other = tmp_path / 'other.jsonl'
    other.write_text(json.dumps({'index': 0, 'key': 'feedfeedfeedfeed'}) + '\n')
    proc = dsbeam('design', _write(tmp_path / 's.yaml', SWEEP), '--out', str(other),
                  '--serial')
    assert proc.returncode == 2 and 'another sweep' in proc.stderr
    assert other.read_text().count('\n') == 1                     # left as it was


def test_no_design_option_is_reached_by_an_abbreviation(tmp_path):
    proc = dsbeam('design', _write(tmp_path / 's.yaml', SWEEP), '--ou', 'x.jsonl')
    assert proc.returncode == 2 and 'unrecognized arguments' in proc.stderr


def test_a_design_without_equilibrium_is_a_result_line_with_the_reason(tmp_path):
    # Free rods cannot hold a bent unloaded shape: the line says why, the exit status is 1.
    path = _write(tmp_path / 'd.yaml', 'length: 0.3\ndisk_count: 5\nrod_ends: free\n'
                                       'a: [-2, 0]\n')
    proc = dsbeam('design', path)
    (line,) = [json.loads(t) for t in proc.stdout.splitlines()]
    assert proc.returncode == 1 and 'needs held rods' in line['error']
    assert 'ratio' not in line


def test_a_torsion_sweep_of_a_bent_arm_plots_both_ratios(tmp_path):
    # Bent in the y-z plane, the stiffness across it needs the joints' torsional rigidity.
    sweep = _write(tmp_path / 't.yaml',
                   'base: {length: 0.3, body_length: 0.4, disk_count: 6, a: [-5, 0], '
                   'statics: 3d}\nsweep: {joint_torsion_stiffness: [0.01, 1.0, null]}\n')
    out, png = tmp_path / 't.jsonl', tmp_path / 't.png'
    proc = dsbeam('design', sweep, '--out', str(out), '--serial', '--plot', str(png))
    assert proc.returncode == 0, proc.stderr
    lines = lines_of(out)
    assert [ln['statics'] for ln in lines] == ['3d'] * 3
    across = [ln['out_of_plane_tip_stiffness'] for ln in lines]
    assert across[0] < across[1] < across[2]          # stiffer with stiffer joints, rigid most
    assert lines[2]['twist_stiffness'] is None
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_a_design_that_twists_is_evaluated_in_3d():
    base = {'length': 0.3, 'body_length': 0.4, 'disk_count': 10}
    planar = evaluate(base)
    twisting = evaluate({**base, 'joint_torsion_stiffness': 0.5})
    assert planar['statics'] == 'planar' and 'twist_stiffness' not in planar
    assert twisting['statics'] == '3d' and 'twist' in twisting['why_3d']
    # Joints in series (0.05 N m/rad) and the rods' bending and torsion in parallel with them.
    assert twisting['twist_stiffness'] > 0.5 / 10
    # The triangle is isotropic in bending; twisting joints do not change the lateral stiffness.
    assert twisting['out_of_plane_tip_stiffness'] == pytest.approx(planar['tip_stiffness'],
                                                                   rel=0.01)
    assert twisting['tip_stiffness'] == pytest.approx(planar['tip_stiffness'], rel=0.01)


def test_clearance_gives_the_secant_stiffness_under_the_probe_force():
    ideal = evaluate({'layout': 'prototype', 'length': 0.3, 'body_length': 0.3,
                      'disk_count': 10})
    loose = evaluate({'layout': 'prototype', 'length': 0.3, 'body_length': 0.3,
                      'disk_count': 10, 'hole_clearance': 2e-4}, probe_force=0.05)
    assert loose['stiffness'] == 'secant' and ideal['stiffness'] == 'tangent'
    assert loose['centre_stiffness'] < ideal['centre_stiffness']


def test_kin_statics_with_disk_physics():
    requests = [
        {'length': 0.3, 'a': [-3.0, 0.0], 'b': [0.0, 0.0], 'sample_s': [0.0, 0.3],
         'loads': [{'s': 0.3, 'force': [0.0, 0.1, 0.0]}], 'disks': {'disk_count': 30}},
        {'length': 0.3, 'a': [-3.0, 1.0], 'b': [0.0, 0.0]},
        {'length': 0.3, 'a': [0.0, 0.0], 'b': [0.0, 0.0], 'disks': {'spacing': 2}},
        {'length': 0.3, 'a': [0.0, 0.0], 'b': [0.0, 0.0], 'physics': 'disc'},
        {'length': 0.3, 'a': [0.0, 0.0], 'b': [0.0, 0.0], 'disks': {'disk_count': 10},
         'loads': [{'s': 0.3, 'force': [0.2, 0.0, 0.0]}]},
    ]
    proc = dsbeam('kin', 'statics', '--physics', 'disks',
                  stdin='\n'.join(json.dumps(r) for r in requests) + '\n')
    assert proc.returncode == 0, proc.stderr
    answers = [json.loads(t) for t in proc.stdout.splitlines()]
    first = answers[0]
    assert first['tier'] == 'statics_disks_elastic' and first['disk_count'] == 30
    np.testing.assert_allclose(first['samples'][0], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(first['samples'][1], first['tip']['position'])
    compliance = np.array(first['tip_compliance'])
    assert compliance.shape == (3, 3) and compliance[0, 0] > 0
    bent = answers[1]                          # out of the y-z plane: the 3D model, and why
    assert bent['statics'] == '3d' and 'out of the y-z plane' in bent['why_3d']
    six = np.array(bent['tip_compliance'])
    assert six.shape == (6, 6) and np.allclose(six, six.T, atol=1e-9 * np.abs(six).max())
    assert answers[4]['statics'] == '3d' and 'out-of-plane force' in answers[4]['why_3d']
    assert answers[4]['tip']['position'][0] > 0     # pushed along +x, it moved along +x
    assert 'unknown design parameter' in answers[2]['error']
    assert '"physics" must be one of' in answers[3]['error']
    proc = dsbeam('kin', 'racks', '--physics', 'disks', stdin='')
    assert proc.returncode == 2 and 'for the statics operation' in proc.stderr
