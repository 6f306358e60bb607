"""Hostile inputs to the library boundary: every one answered or refused with a reason, fast.

Seeded hypothesis fuzz (bounded example counts for CI; ``scripts`` run longer) over the model
library's public functions, each ``dsbeam kin`` operation (in process: the same answer_line the
console script runs), the trajectory file and the YAML reader. Counts per class are in the
controller docs.
"""

import json
import math
import os

import numpy as np
import pytest
from dsbeam_control.cli import kin
from dsbeam_control.cli.files import read_trajectory
from dsbeam_control.kinematics import (
    ArmGeometry,
    KinematicsError,
    configuration_from_racks,
    make_tier,
    rack_lengths_exact,
    solve_ik,
)
from dsbeam_control.kinematics.statics import RACKS_MODELS, solve_statics
from dsbeam_control.safe_input import MAX_DEPTH, InputError, load_yaml, read_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

FUZZ = settings(max_examples=int(os.environ.get('DSBEAM_FUZZ_EXAMPLES', '150')), deadline=None,
                derandomize=True, suppress_health_check=[HealthCheck.too_slow])
GEOMETRY = ArmGeometry.default()
TIER = make_tier('exact_3d')

# Numbers as a hostile client sends them: huge, tiny, negative zero, exactly at limits.
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 1e-300, 5e-324, 0.0, -0.0, 0.05, 0.35, 0.2]),
    st.integers(min_value=-10 ** 30, max_value=10 ** 30))
json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), numbers.filter(lambda v: not (
        isinstance(v, float) and not math.isfinite(v))), st.text(max_size=8),
        st.just(10 ** 400)),
    lambda children: st.one_of(st.lists(children, max_size=7),
                               st.dictionaries(st.sampled_from(
                                   ['length', 'a', 'b', 'racks', 'position', 'direction',
                                    'seed', 'loads', 'racks_model', 'sample_s', 's', 'force',
                                    'x']), children, max_size=6)),
    max_leaves=25)


def _answer(operation, line):
    out = kin.answer_line(operation, line, GEOMETRY, TIER)
    obj = json.loads(out)               # strict JSON, one object per line
    assert isinstance(obj, dict)
    return obj


@pytest.mark.parametrize('operation', kin.OPERATIONS)
@FUZZ
@given(request=json_values)
def test_every_kin_line_gets_one_answer(operation, request):
    obj = _answer(operation, json.dumps(request))
    assert ('error' in obj) != (len(obj) > 0 and 'error' not in obj)


@pytest.mark.parametrize('line, reason', [
    ('[' * 3000 + ']' * 3000, 'nested too deeply'),
    ('{"racks": [%s, 0.2, 0.2, 0.2, 0.2, 0.2]}' % ('9' * 5000), 'not usable JSON'),
    ('{"length": %s, "a": [0, 0], "b": [0, 0]}' % ('1' * 400), 'out of range'),
    ('{"racks": [1e300, 0.2, 0.2, 0.2, 0.2, 0.2]}', 'outside the range any rack'),
    ('{"racks": [0.2, 0.2, 0.2, 0.2, 1e300, 0.2]}', 'outside the range any rack'),
    ('{"length": 0.2, "a": [0, 0], "b": [0, 0, 5]}', 'list of 2 numbers'),
    ('"' + 'x' * (kin.MAX_LINE + 1) + '"', 'at most'),
])
def test_absurd_kin_lines_are_refused_for_what_they_are(line, reason):
    operation = 'config' if 'racks' in line else 'racks'
    assert reason in _answer(operation, line)['error']


def test_kin_keeps_answering_after_hostile_lines():
    import io
    lines = ['[' * 3000 + ']' * 3000, '{"racks": [%s]}' % ('9' * 5000), 'nonsense',
             json.dumps({'length': 0.2, 'a': [0, 0], 'b': [0, 0]})]
    out = io.StringIO()
    kin.run('racks', io.StringIO('\n'.join(lines) + '\n'), out, GEOMETRY, TIER)
    answers = [json.loads(line) for line in out.getvalue().splitlines()]
    assert len(answers) == 4 and all('error' in a for a in answers[:3])
    np.testing.assert_allclose(answers[3]['racks'],
                               rack_lengths_exact(GEOMETRY, [0.2, 0, 0, 0, 0]), atol=1e-15)


@FUZZ
@given(racks=st.lists(numbers, min_size=6, max_size=6))
def test_configuration_from_racks_answers_or_refuses(racks):
    try:
        est = configuration_from_racks(GEOMETRY, racks)
    except KinematicsError as exc:
        assert str(exc)
        return
    assert np.all(np.isfinite(est.x)) and math.isfinite(est.residual)


@FUZZ
@given(position=st.lists(numbers, min_size=3, max_size=3),
       direction=st.lists(numbers, min_size=3, max_size=3))
def test_ik_answers_or_refuses_and_never_ignores_the_direction(position, direction):
    try:
        result = solve_ik(GEOMETRY, position, direction, max_iterations=20)
    except KinematicsError as exc:
        assert str(exc)
        return
    assert np.all(np.isfinite(result.x))
    if result.converged:
        d = np.asarray(direction, dtype=float)
        d = d / np.max(np.abs(d))
        d = d / np.linalg.norm(d)
        assert result.rotation[:, 2] @ d > 1 - 1e-6


def test_huge_directions_are_directions():
    target = TIER.tip_pose(GEOMETRY, np.array([0.2, 2.0, 0.0, 0.0, 0.0]))
    p, rot = target
    for scale in (1e300, 1e-300):
        result = solve_ik(GEOMETRY, p, rot[:, 2] * scale)
        assert result.converged and result.direction_error < 1e-6
    with pytest.raises(KinematicsError, match='non-zero'):
        solve_ik(GEOMETRY, p, [0.0, -0.0, 0.0])


@pytest.mark.parametrize('model', RACKS_MODELS)
@pytest.mark.parametrize('source', ['configuration', 'racks'])
def test_statics_samples_both_ends_inclusive(model, source):
    # s = 0 and s = L are the base and the tip for every racks model, L as the caller gave it.
    x = [0.25, 3.0, -2.0, 4.0, 1.0]
    request = {'loads': [{'s': 0.12, 'force': [0.3, -0.2, 0.1]}], 'racks_model': model}
    if source == 'racks':
        q = rack_lengths_exact(GEOMETRY, np.array(x)).tolist()
        request['racks'] = q
        length = float(np.mean(q[:3]))
    else:
        request.update(length=x[0], a=x[1:3], b=x[3:5])
        length = x[0]
    request['sample_s'] = [0.0, length]
    obj = _answer('statics', json.dumps(request))
    assert 'error' not in obj, obj
    result = solve_statics(GEOMETRY, loads=request['loads'], racks_model=model,
                           **({'racks': q} if source == 'racks' else {'configuration': x}))
    # Elastic racks strain: the solved arm is longer or shorter than L by under a micrometre.
    strained = abs(result.s[-1] - length)
    assert strained < 1e-6 and (model == 'elastic' or strained < 1e-15)
    np.testing.assert_allclose(obj['samples'][0], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(obj['samples'][1], obj['tip']['position'],
                               atol=strained + 1e-15)
    request['sample_s'] = [length * 1.001]
    assert 'must lie in [0, L' in _answer('statics', json.dumps(request))['error']


# ------------------------------------------------------------------------------- YAML files
def _write(tmp_path, text, name='f.yaml', mode='w'):
    path = tmp_path / name
    with open(path, mode) as stream:
        stream.write(text)
    return str(path)


@pytest.mark.parametrize('text, reason', [
    ('', 'must be a mapping'),
    ('- 1\n- 2\n', 'must be a mapping'),
    ('waypoints: []\n', 'non-empty list'),
    ('waypoints: [{time: .inf, length: 0.2, a: [0, 0], b: [0, 0]}]\n', 'finite'),
    # 1e300 s once ended in a SystemError inside rclpy's Duration: refused before any message.
    ('waypoints: [{time: 1e300, length: 0.2, a: [0, 0], b: [0, 0]}]\n',
     'does not fit a ROS duration'),
    ('waypoints: [{time: 2147483648, length: 0.2, a: [0, 0], b: [0, 0]}]\n',
     r'in \[0, 2147483647\] s'),
    ('waypoints: [{time: -1, length: 0.2, a: [0, 0], b: [0, 0]}]\n',
     'does not fit a ROS duration'),
    ('waypoints: [{time: "1", length: 0.2, a: [0, 0], b: [0, 0]}]\n', 'must be a number'),
    ('waypoints: [{time: 1, length: 0.2, a: [0, 0, 5], b: [0, 0]}]\n', 'list of 2 finite numbers'),
    ('waypoints: [{time: 1, length: 0.2, a: [0, 0], b: [0, 0], extra: 1}]\n', 'needs exactly'),
    ('waypoints: [{time: 1, tip: [0, 0, 0.2], direction: [0, 0]}]\n', 'list of 3 finite numbers'),
    ('waypoints: [{time: %s, length: 0.2, a: [0, 0], b: [0, 0]}]\n' % ('9' * 400),
     'out of range'),
    ('{1: 2, a: 3}\n', 'keys must be text'),
    ('a: &x [1]\n' + ''.join('%s: &%s [*%s, *%s, *%s, *%s, *%s, *%s, *%s, *%s]\n' % (
        c, c, p, p, p, p, p, p, p, p) for p, c in zip('xbcdefgh', 'bcdefghi', strict=True)),
     'values'),
    ('waypoints: ' + '[' * 5000 + ']' * 5000 + '\n', 'nested too deeply'),
    ('waypoints: [\n', 'not valid YAML'),
    ('!!python/object/apply:os.system ["true"]\n', 'not valid YAML'),
    ('speed_scaling: [1]\nwaypoints: [{time: 1, length: 0.2, a: [0, 0], b: [0, 0]}]\n',
     'must be a number'),
])
def test_trajectory_files_are_read_strictly(tmp_path, text, reason):
    path = _write(tmp_path, text)
    with pytest.raises(InputError, match=reason):
        read_trajectory(path)


def test_a_duration_message_is_whole_nanoseconds_or_refused():
    from dsbeam_control.ros_msgs import duration_msg, seconds
    # Rounding carries into the seconds (nanosec stays below 1e9, as a Duration must).
    for value, sec, nanosec in ((0.9999999999, 1, 0), (1.5, 1, 500_000_000), (0.0, 0, 0),
                                (2 ** 31 - 1, 2 ** 31 - 1, 0)):
        d = duration_msg(value)
        assert (d.sec, d.nanosec) == (sec, nanosec), value
        assert abs(seconds(d) - value) <= 1e-9 * max(1.0, value)
    for value in (1e300, -0.5, float('nan'), float('inf'), 2.0 ** 31):
        with pytest.raises(ValueError, match='does not fit a ROS duration'):
            duration_msg(value)


def test_files_that_are_not_small_regular_utf8_text(tmp_path):
    with pytest.raises(InputError, match='not a regular file'):
        read_text('/dev/zero')
    with pytest.raises(InputError, match='not a regular file|Is a directory'):
        read_text(str(tmp_path))
    with pytest.raises(InputError, match='No such file'):
        read_text(str(tmp_path / 'missing.yaml'))
    with pytest.raises(InputError, match='bytes, at most'):
        read_text(_write(tmp_path, 'a: 1\n' * 300000))
    with pytest.raises(InputError, match='not UTF-8'):
        read_text(_write(tmp_path, b'a: \xff\xfe\n', 'b.yaml', 'wb'))
    with pytest.raises(InputError, match='non-empty string'):
        read_text('')


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    # Opening a FIFO blocks until a writer comes: the type is checked first. Run in a thread so
    # a regression ends the test instead of hanging it.
    import threading
    fifo = str(tmp_path / 'trajectory.yaml')
    os.mkfifo(fifo)
    link = tmp_path / 'link.yaml'
    link.symlink_to(fifo)
    for path in (fifo, str(link)):
        box = []
        worker = threading.Thread(target=lambda p=path, b=box: b.append(_refusal(p)), daemon=True)
        worker.start()
        worker.join(5.0)
        assert box and 'not a regular file' in box[0], box


def _refusal(path):
    try:
        read_text(path)
    except InputError as exc:
        return str(exc)
    return 'read'


@FUZZ
@given(text=st.text(alphabet=st.characters(codec='utf-8'), max_size=300) | st.sampled_from([
    '{a: [', '&a [*a]', '- !!binary x', '? [1]\n: 2', 'a: !!float nan', '[' * 200]))
def test_yaml_reader_answers_or_refuses_any_text(text):
    try:
        load_yaml(text, 'fuzz')
    except InputError as exc:
        assert str(exc).startswith('fuzz')


def test_exponents_without_a_dot_are_numbers():
    assert load_yaml('a: 1e-3\nb: -2E+2\nc: 1.5e300\nd: 12\ne: 1_0e1', 'n') == {
        'a': 1e-3, 'b': -200.0, 'c': 1.5e300, 'd': 12, 'e': 100.0}


def test_depth_limit_is_stated():
    load_yaml('a: ' + '[' * (MAX_DEPTH - 1) + ']' * (MAX_DEPTH - 1), 'deep')
    with pytest.raises(InputError, match='nested too deeply'):
        load_yaml('a: ' + '[' * (MAX_DEPTH + 1) + ']' * (MAX_DEPTH + 1), 'deep')
