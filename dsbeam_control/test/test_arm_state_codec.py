"""ArmState bytes: our encoder against rclpy's serializer, and the float angles against numpy."""

import dataclasses
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from dsbeam_control.arm_state_codec import (
    ArmStateEncoder,
    arm_state_angles,
    encode_fields,
    quaternion_floats,
)
from dsbeam_control.kinematics import RACK_NAMES
from dsbeam_control.kinematics.snapshot import ArmSnapshot
from dsbeam_control.kinematics.so3 import exp_so3, quaternion_from_matrix
from dsbeam_control.ros_msgs import arm_state_msg
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message

from dsbeam_msgs.msg import ArmState

TEXT = st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
               max_size=12)
FINITE = st.floats(-1e3, 1e3, allow_nan=False)
SPECIAL = st.sampled_from([float('nan'), float('inf'), 0.0, 3.5])


def _rotation(vector):
    return exp_so3(np.asarray(vector, dtype=float))


@st.composite
def snapshots(draw):
    length = draw(st.floats(0.0, 0.5))
    x = np.array([length] + [draw(st.floats(-30.0, 30.0)) for _ in range(4)])
    valid = draw(st.booleans())
    return ArmSnapshot(
        racks=np.array([draw(FINITE) for _ in range(6)]), x=x,
        tip_position=np.array([draw(FINITE) for _ in range(3)]),
        tip_rotation=_rotation([draw(st.floats(-3.1, 3.1)) for _ in range(3)]),
        backbone=None, frames=None, residual=draw(FINITE),
        rack_strain=np.array([draw(FINITE) for _ in range(6)]),
        tensions=np.array([draw(FINITE) for _ in range(draw(st.sampled_from([0, 6])))]),
        tier=draw(TEXT), tier_reason=draw(TEXT), ignored=tuple(draw(st.lists(TEXT, max_size=3))),
        valid=valid, message=draw(TEXT), bay_buckling=draw(SPECIAL))


def _same(a, b):
    return a == b or (math.isnan(a) and math.isnan(b))


@settings(max_examples=200, deadline=None)
@given(snapshot=snapshots(), sec=st.integers(-2 ** 31, 2 ** 31 - 1),
       nanosec=st.integers(0, 10 ** 9 - 1))
def test_rclpy_reads_the_bytes_as_the_typed_message(snapshot, sec, nanosec):
    data = ArmStateEncoder().encode(snapshot, sec, nanosec)
    typed = arm_state_msg(snapshot, Time(sec=sec, nanosec=nanosec))
    # Equal as messages (rclpy's serializer leaves its alignment padding uninitialised, so
    # the bytes can differ there), and of the same length.
    assert len(data) == len(serialize_message(typed))
    back = deserialize_message(data, ArmState)
    nan = math.isnan(snapshot.bay_buckling)
    if nan:
        assert math.isnan(back.bay_buckling_factor)
        back.bay_buckling_factor = typed.bay_buckling_factor = 0.0
    assert back == typed
    if nan:
        back.bay_buckling_factor = float('nan')
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nanosec)
    assert back.header.frame_id == 'dsbeam_base' and list(back.rack_name) == list(RACK_NAMES)
    assert back.configuration.length == snapshot.x[0]
    assert list(back.rack_position) == snapshot.racks.tolist()
    assert list(back.rack_tension) == snapshot.tensions.tolist()
    assert back.valid == snapshot.valid and back.tier == snapshot.tier
    assert back.validity_message == ('' if snapshot.valid else snapshot.message)
    assert list(back.ignored) == list(snapshot.ignored)
    assert _same(back.bay_buckling_factor, snapshot.bay_buckling)


@settings(max_examples=200, deadline=None)
@given(snapshot=snapshots())
def test_the_float_angles_are_the_snapshots(snapshot):
    if snapshot.x[0] < 1e-6:
        return        # ArmSnapshot.angles divides by L (the L = 0 case has its own test)
    tip, mean, direction, offset = snapshot.angles()
    f_tip, f_mean, f_direction, f_offset = arm_state_angles(snapshot.x, snapshot.tip_position)
    np.testing.assert_allclose(f_tip, tip, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f_mean, mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f_direction, direction, rtol=0, atol=1e-12)
    assert abs(math.hypot(*f_direction) - 1.0) < 1e-14
    assert f_offset == pytest.approx(offset, rel=1e-9, abs=1e-9)


def test_the_fully_retracted_arm_has_finite_angles():
    # L = 0: U = 0 and U - V / L has the limit 0 (its closed form a L / 2 + b L^2 / 6).
    tip, mean, direction, offset = arm_state_angles([0.0, 12.0, -4.0, 30.0, 7.0],
                                                    [0.0, 0.0, 0.0])
    assert tip == (0.0, 0.0) and mean == (0.0, 0.0)
    assert direction == (0.0, -0.0, 1.0) and offset == 0.0
    # Near straight, the sinc series holds: no 0 / 0.
    _, mean, direction, _ = arm_state_angles([0.2, 1e-12, 0.0, 0.0, 0.0], [0, 0, 0.2])
    assert direction[2] == 1.0 and abs(direction[1] + mean[0]) < 1e-24


@pytest.mark.parametrize('seed', range(3))
def test_the_float_quaternion_is_so3s_on_every_branch(seed):
    rng = np.random.default_rng(seed)
    # Every branch: near identity (trace > 0) and near half turns about each axis.
    vectors = list(rng.normal(size=(50, 3)) * 0.3)
    for axis in np.eye(3):
        vectors += [axis * (math.pi - 1e-3) + rng.normal(size=3) * 1e-4 for _ in range(5)]
    for v in vectors:
        rot = _rotation(v)
        np.testing.assert_allclose(quaternion_floats(rot), quaternion_from_matrix(rot),
                                   rtol=0, atol=1e-14)


def test_a_held_snapshot_is_restamped_a_new_one_encoded():
    snap = ArmSnapshot(np.zeros(6), np.array([0.2, 1.0, 0.0, 0.0, 0.0]), np.array([0, 0, 0.2]),
                       np.eye(3), None, None, 0.0, np.zeros(6), np.zeros(0), 'kinematic', '',
                       (), True, 'ok')
    encoder = ArmStateEncoder()
    first, second = encoder.encode(snap, 1, 2), encoder.encode(snap, 3, 4)
    assert first[12:] == second[12:] and first[4:12] != second[4:12]
    assert deserialize_message(second, ArmState).header.stamp.sec == 3
    moved = ArmSnapshot(np.ones(6), *([snap.x] + [getattr(snap, f) for f in (
        'tip_position', 'tip_rotation', 'backbone', 'frames', 'residual', 'rack_strain',
        'tensions', 'tier', 'tier_reason', 'ignored', 'valid', 'message')]))
    assert list(deserialize_message(encoder.encode(moved, 5, 6), ArmState).rack_position) == [
        1.0] * 6
    # The encoder's buffer is its own: the returned bytes do not change with the next stamp.
    assert bytes(encode_fields(snap))[12:] == first[12:]


@settings(max_examples=100, deadline=None)
@given(first=st.lists(snapshots(), min_size=1, max_size=4), data=st.data())
def test_one_encoder_writes_every_snapshot_as_a_fresh_encoding_would(first, data):
    # A moving arm: snapshots of one layout with new values, then a new layout (a scene, an
    # invalid state), and back; one encoder throughout, as a node's.
    encoder, k = ArmStateEncoder(), 0
    for snapshot in first:
        moved = dataclasses.replace(
            snapshot, racks=snapshot.racks + 1e-3, residual=data.draw(FINITE),
            x=snapshot.x * data.draw(st.floats(0.5, 1.0)), tensions=snapshot.tensions * 2.0,
            tip_position=snapshot.tip_position[::-1].copy(), bay_buckling=data.draw(SPECIAL))
        for snap in (snapshot, moved, moved, first[0]):
            k += 1
            data_bytes = encoder.encode(snap, k, 7)
            assert data_bytes[12:] == bytes(encode_fields(snap))[12:]
            assert deserialize_message(data_bytes, ArmState).header.stamp.sec == k
