"""``dsbeam kin``: the JSON-lines interface, through the installed console script."""

import json
import shutil
import subprocess

import numpy as np
import pytest
from dsbeam_control.kinematics import make_tier

DSBEAM = shutil.which('dsbeam')
pytestmark = pytest.mark.skipif(DSBEAM is None, reason='run through ros2_ws/run test')


def kin(operation, lines, *options):
    proc = subprocess.run([DSBEAM, 'kin', operation, *options], input='\n'.join(lines) + '\n',
                          capture_output=True, text=True, timeout=60, check=True)
    return [json.loads(line) for line in proc.stdout.splitlines()]


def test_racks_tip_config_ik_round_trip(geometry):
    config = {'length': 0.3, 'a': [5.0, -3.0], 'b': [10.0, 20.0]}
    (racks,) = kin('racks', [json.dumps(config)])
    expected = make_tier('exact_3d').rack_lengths(geometry, [0.3, 5, -3, 10, 20])
    np.testing.assert_allclose(racks['racks'], expected, atol=1e-15)
    (back,) = kin('config', [json.dumps(racks)])
    np.testing.assert_allclose([back['length'], *back['a'], *back['b']], [0.3, 5, -3, 10, 20],
                               atol=1e-9)
    assert abs(back['residual']) < 1e-12
    (tip,) = kin('tip', [json.dumps(config)])
    rotation = np.array(tip['rotation'])
    assert rotation.shape == (3, 3)
    (ik,) = kin('ik', [json.dumps({'position': tip['position'],
                                   'direction': rotation[:, 2].tolist(), 'seed': config})])
    assert ik['converged'] and ik['position_error'] < 1e-9 and ik['direction_error'] < 1e-9
    np.testing.assert_allclose([ik['length'], *ik['a'], *ik['b']], [0.3, 5, -3, 10, 20],
                               atol=1e-6)


def test_bad_lines_get_specific_errors_and_order_is_kept():
    good = json.dumps({'length': 0.2, 'a': [0, 0], 'b': [0, 0]})
    lines = [good, '{"length": 0.2, "a": [0, 0]}', 'not json', '[1, 2]',
             '{"length": 0.6, "a": [0, 0], "b": [0, 0]}',
             '{"length": 0.2, "a": [0, 0, 1], "b": [0, 0]}',
             '{"length": "0.2", "a": [0, 0], "b": [0, 0]}',
             '{"length": 0.2, "a": [99, 0], "b": [0, 0]}',
             good]
    out = kin('racks', lines)
    assert len(out) == len(lines)
    assert 'racks' in out[0] and 'racks' in out[-1]
    errors = [o['error'] for o in out[1:-1]]
    assert 'missing field "b"' in errors[0]
    assert 'not valid JSON' in errors[1]
    assert 'JSON object' in errors[2]
    assert 'outside [0.05, 0.35]' in errors[3]
    assert 'list of 2 numbers' in errors[4]
    assert '"length" must be a number' in errors[5]
    assert 'bend too strong' in errors[6]


def test_the_console_script_answers_hostile_lines_and_goes_on():
    lines = ['[' * 3000 + ']' * 3000, '{"racks": [%s]}' % ('9' * 5000),
             '{"racks": [1e300, 0.2, 0.2, 0.2, 0.2, 0.2]}', json.dumps({'racks': [0.2] * 6})]
    out = kin('config', lines)
    assert len(out) == 4 and all('error' in o for o in out[:3]) and 'length' in out[3]


def test_nan_and_unreachable_targets():
    out = kin('ik', ['{"position": [0, 0, 0.5], "direction": [0, 0, 1]}',
                     '{"position": [0, 0, NaN], "direction": [0, 0, 1]}',
                     '{"position": [0, 0, 0.2], "direction": [0, 0, 0]}'])
    assert out[0]['converged'] is False and out[0]['position_error'] > 0.1
    assert 'finite' in out[1]['error']
    assert 'non-zero' in out[2]['error']
    out = kin('config', ['{"racks": [0.2, 0.2, 0.2]}', '{"racks": [1, 1, 1, 1, 1, 1]}'])
    assert 'list of 6 numbers' in out[0]['error']
    assert 'outside the range any rack' in out[1]['error']


def test_tiers_and_geometry_options(tmp_path):
    listing = subprocess.run([DSBEAM, 'kin', '--list-tiers'], capture_output=True, text=True,
                             check=True, timeout=60).stdout
    for name in ('first_order', 'planar', 'exact_3d', 'disk_chain', 'reference'):
        assert name in listing
    config = json.dumps({'length': 0.3, 'a': [10.0, 0], 'b': [0, 0]})
    first = kin('racks', [config], '--tier', 'first_order')[0]['racks']
    exact = kin('racks', [config], '--tier', 'planar')[0]['racks']
    assert 0 < max(abs(f - e) for f, e in zip(first, exact, strict=True)) < 1e-4
    arm = tmp_path / 'arm.yaml'
    arm.write_text('length_max: 0.25\n')
    out = kin('racks', [config], '--geometry', str(arm))
    assert 'outside [0.05, 0.25]' in out[0]['error']
    bad = tmp_path / 'bad.yaml'
    bad.write_text('length_max: 9\n')
    proc = subprocess.run([DSBEAM, 'kin', 'racks', '--geometry', str(bad)], input='',
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'length_max' in proc.stderr


def test_statics_operation():
    line = {'length': 0.3, 'a': [0, 0], 'b': [0, 0], 'racks_model': 'free',
            'loads': [{'s': 0.3, 'force': [1e-3, 0, 0]}], 'sample_s': [0.0, 0.15, 0.3]}
    out = kin('statics', [json.dumps(line),
                          json.dumps({**line, 'racks_model': 'rigid'}),
                          json.dumps({**line, 'racks_model': 'soft'}),
                          json.dumps({**line, 'loads': [{'s': 0.5, 'force': [1, 0, 0]}]}),
                          json.dumps({'racks': [0.3] * 3, 'loads': []})])
    free, rigid = out[0], out[1]
    assert free['tier'] == 'statics_free' and rigid['tier'] == 'statics_rigid'
    assert len(free['samples']) == 3 and free['tensions'] == [0.0] * 6
    # Plain cantilever: tip deflection F L^3 / (3 EI) under a tip load.
    from dsbeam_control.kinematics import ArmGeometry
    expected = 1e-3 * 0.3 ** 3 / (3 * ArmGeometry.default().ei)
    assert free['tip']['position'][0] == pytest.approx(expected, rel=0.01)
    assert rigid['tip']['position'][0] < 0.01 * expected  # held racks lock the tip
    assert 'racks_model' in out[2]['error']
    assert 'outside the arm' in out[3]['error']
    assert 'list of 6 numbers' in out[4]['error']


@pytest.mark.parametrize('flags,match', [
    ([], 'exactly one of --sim'), (['--sim', '--can'], 'exactly one of --sim'),
    (['--sim', '--emulate'], '--emulate goes with --can'),
    (['--can', '--scene', 'x.yaml'], '--scene goes with --sim'),
    (['--can', '--one-process'], '--one-process goes with --sim'),
])
def test_bringup_refuses_unclear_stacks(flags, match):
    proc = subprocess.run([DSBEAM, 'bringup', *flags], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and match in proc.stderr


def test_each_stack_gets_its_own_emulated_can_bus(monkeypatch):
    # bringup --can --emulate: one udp_multicast port per ROS domain and namespace, so two arms
    # (or two runs in two domains) never share the drives' bus.
    from dsbeam_control.bringup import drives_port
    ports = set()
    for domain in ('0', '17', '101', '232'):
        monkeypatch.setenv('ROS_DOMAIN_ID', domain)
        for namespace in ('/', '/left', '/right', '/arm_3'):
            port = drives_port(namespace)
            assert 1024 < port < 65536
            ports.add(port)
    assert len(ports) == 16


def test_no_option_is_reached_by_an_abbreviation():
    proc = subprocess.run([DSBEAM, 'move', '--tolerance-c', '3', '--length', '0.2'],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and 'unrecognized arguments: --tolerance-c' in proc.stderr, (
        proc.stderr)


@pytest.mark.parametrize('argv', [['--tolerance', '1e-3'], ['--tolerance=1e-3'],
                                  ['--tolerance']])
def test_a_removed_option_is_refused_with_its_replacement_and_unit(argv):
    # An earlier release's --tolerance (metres) was silently taken as --tolerance-counts.
    proc = subprocess.run([DSBEAM, 'move', '--length', '0.2', *argv],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and proc.stdout == '', proc.stdout
    message = proc.stderr.strip().splitlines()[-1]
    assert '--tolerance was removed' in message and '--tolerance-counts' in message, message
    assert 'metres' in message and 'encoder counts' in message, message


def test_follow_with_a_time_beyond_ros_time_answers_in_one_json_line(tmp_path):
    import json
    path = tmp_path / 'far.yaml'
    path.write_text('waypoints: [{time: 1.0e+300, length: 0.2, a: [0, 0], b: [0, 0]}]\n')
    proc = subprocess.run([DSBEAM, 'follow', str(path), '--timeout', '5'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and 'Traceback' not in proc.stderr, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not out['success'] and 'does not fit a ROS duration' in out['message'], out


def test_a_one_process_stack_needs_the_simulator_and_the_controller():
    from dsbeam_control.bringup import Stack
    for kwargs in ({'sim': False, 'can': True}, {'controller': False}):
        with pytest.raises(ValueError, match='needs sim and controller'):
            Stack(one_process=True, **kwargs)


@pytest.mark.parametrize('text, expected', [
    ('rate:=300.0', ('rate', 300.0)), ('loop:=timer', ('loop', 'timer')),
    ('servo_quantise:=false', ('servo_quantise', False)), ('scene_file:=/a/b:c.yaml',
                                                         ('scene_file', '/a/b:c.yaml'))])
def test_one_process_parameters_are_read_as_ros_reads_them(text, expected):
    from dsbeam_control.bringup import parameter_item
    assert parameter_item(text) == expected


@pytest.mark.parametrize('text', ['rate=3', ':=3', 'rate'])
def test_a_parameter_without_its_name_or_value_is_refused_by_name(text):
    from dsbeam_control.bringup import parameter_item
    with pytest.raises(ValueError, match='name:=value, got'):
        parameter_item(text)
