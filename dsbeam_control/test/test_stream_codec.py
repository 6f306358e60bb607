"""The stream messages' bytes: our codec against rclpy's own serializer, and hostile bytes."""

import struct

import numpy as np
import pytest
from dsbeam_control.stream_codec import MAX_ENTRIES, Decoder, Encoder, decode
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from dsbeam_msgs.msg import RackCommand

# (message type, the names of its three arrays)
LAYOUTS = ((JointState, ('position', 'velocity', 'effort')),
           (RackCommand, ('position', 'velocity', 'acceleration')))
TEXT = st.text(st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
               max_size=12)
ARRAY = st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), max_size=9)
MESSAGE = st.tuples(st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 2 ** 32 - 1), TEXT,
                    st.lists(TEXT, max_size=8), ARRAY, ARRAY, ARRAY)


def _message(cls, fields, content):
    sec, nanosec, frame, names, *arrays = content
    msg = cls(name=names, **{f: [float(v) for v in a] for f, a in zip(fields, arrays,
                                                                          strict=True)})
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = sec, nanosec, frame
    return msg


@pytest.mark.parametrize('cls, fields', LAYOUTS)
@settings(max_examples=150, deadline=None)
@given(content=MESSAGE)
def test_encoded_bytes_read_back_by_rclpy_as_the_message(cls, fields, content):
    sec, nanosec, frame, names, *arrays = content
    back = deserialize_message(Encoder(frame, names).encode(sec, nanosec, *arrays), cls)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nanosec)
    assert back.header.frame_id == frame and list(back.name) == names
    for field, values in zip(fields, arrays, strict=True):
        assert list(getattr(back, field)) == values


@pytest.mark.parametrize('cls, fields', LAYOUTS)
@settings(max_examples=150, deadline=None)
@given(content=MESSAGE)
def test_rclpy_bytes_decoded_as_the_message(cls, fields, content):
    sec, nanosec, frame, names, *arrays = content
    decoded = decode(serialize_message(_message(cls, fields, content)))
    assert (decoded.sec, decoded.nanosec, decoded.frame_id, decoded.name) == (
        sec, nanosec, frame, names)
    assert decoded.stamp == sec + 1e-9 * nanosec
    for got, values in zip((decoded.first, decoded.second, decoded.third), arrays,
                           strict=True):
        assert got.dtype == np.float64 and got.tolist() == values


def test_one_decoder_follows_writers_whose_names_differ():
    # The decoder keeps the last writer's frame and names: a message of another writer (other
    # names, or a name of the same length but other letters) must be parsed again.
    decoder = Decoder()
    streams = [Encoder('dsbeam_base', ['a', 'b']), Encoder('dsbeam_base', ['a', 'c']),
               Encoder('', ['rack_p0']), Encoder('dsbeam_base', ['a', 'b', 'c'])]
    for k in range(12):
        encoder = streams[k % len(streams)]
        got = decoder(encoder.encode(k, 0, [float(k)], [], [1.0, 2.0]))
        assert got.name == encoder.names and got.first.tolist() == [float(k)]
        assert got.second.size == 0 and got.third.tolist() == [1.0, 2.0]


@settings(max_examples=100, deadline=None)
@given(content=MESSAGE, changes=st.lists(st.tuples(st.booleans(), st.integers(0, 2 ** 31 - 1),
                                                   ARRAY), min_size=1, max_size=6))
def test_one_encoder_and_decoder_over_a_stream_match_rclpy_message_by_message(content,
                                                                             changes):
    # Repeated messages (only the stamp new: a holding stream) are decoded from the message
    # before and written into the last layout; a changed value or length is never missed.
    _, _, frame, names, *arrays = content
    encoder, decoder = Encoder(frame, names), Decoder()
    for k, (repeat, sec, values) in enumerate(changes):
        if not repeat:
            arrays[k % 3] = values
        data = encoder.encode(sec, k, *arrays)
        back = deserialize_message(data, RackCommand)    # (rclpy's padding bytes are not zero)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, k)
        assert back.header.frame_id == frame and list(back.name) == names
        assert [list(back.position), list(back.velocity), list(back.acceleration)] == arrays
        got = decoder(data)
        assert (got.sec, got.nanosec, got.frame_id, got.name) == (sec, k, frame, names)
        assert [a.tolist() for a in (got.first, got.second, got.third)] == arrays


def test_a_repeated_message_shares_the_arrays_and_a_changed_one_does_not():
    encoder, decoder = Encoder('dsbeam_base', ['a', 'b']), Decoder()
    first = decoder(encoder.encode(1, 0, [0.1, 0.2], [0.0, 0.0], []))
    again = decoder(encoder.encode(1, 4_000_000, [0.1, 0.2], [0.0, 0.0], []))
    assert again.nanosec == 4_000_000 and again.first is first.first
    assert not again.first.flags.writeable
    moved = decoder(encoder.encode(1, 8_000_000, [0.1, 0.2000001], [0.0, 0.0], []))
    assert moved.first is not first.first and moved.first.tolist() == [0.1, 0.2000001]
    # Another writer with a message of the same length and stamp layout: parsed again.
    other = decoder(Encoder('dsbeam_base', ['a', 'c']).encode(1, 9, [0.1, 0.2000001],
                                                             [0.0, 0.0], []))
    assert other.name == ['a', 'c']


def _big_endian(sec, nanosec, frame, names, arrays):
    """A plain big-endian CDR message of the layout, written here field by field."""
    out = bytearray(b'\x00\x00\x00\x00')

    def align(size):
        out.extend(b'\x00' * ((-(len(out) - 4)) % size))

    def string(text):
        raw = text.encode() + b'\x00'
        align(4)
        out.extend(struct.pack('>I', len(raw)) + raw)
    out.extend(struct.pack('>iI', sec, nanosec))
    string(frame)
    align(4)
    out.extend(struct.pack('>I', len(names)))
    for name in names:
        string(name)
    for values in arrays:
        align(4)
        out.extend(struct.pack('>I', len(values)))
        if values:
            align(8)
            out.extend(struct.pack('>%dd' % len(values), *values))
    return bytes(out)


def test_big_endian_messages_decode_too():
    arrays = ([0.1, -2.5], [], [3.0, 4.0, 5.0])
    got = decode(_big_endian(-7, 12, 'f', ['x', 'yy'], arrays))
    assert (got.sec, got.nanosec, got.frame_id, got.name) == (-7, 12, 'f', ['x', 'yy'])
    assert [a.tolist() for a in (got.first, got.second, got.third)] == list(arrays)


GOOD = Encoder('dsbeam_base', ['rack_p0', 'rack_p1']).encode(1, 2, [0.1, 0.2], [0.0, 0.0],
                                                              [])


def test_every_cut_of_a_message_is_refused_with_the_reason():
    for end in range(len(GOOD)):
        # Before the stamp's end the length is the reason, after it the field cut short.
        with pytest.raises(ValueError, match='cut short' if end >= 12 else
                           'message of %d bytes: shorter than' % end):
            decode(GOOD[:end])


@settings(max_examples=300, deadline=None)
@given(position=st.integers(0, len(GOOD) - 1), value=st.integers(0, 255))
def test_a_changed_byte_decodes_or_is_refused_never_anything_else(position, value):
    damaged = bytearray(GOOD)
    damaged[position] = value
    try:
        got = decode(bytes(damaged))
    except ValueError:
        return
    assert len(got.name) <= MAX_ENTRIES and all(isinstance(n, str) for n in got.name)


@pytest.mark.parametrize('data, reason', [
    (b'\x01\x01\x00\x00' + GOOD[4:], "encapsulation '0101' is not plain CDR"),
    (GOOD[:2] + bytes(range(5)), 'of 7 bytes: shorter than'),
    (GOOD[:12] + struct.pack('<I', 0) + GOOD[16:], 'NUL'),
    (GOOD[:12] + struct.pack('<I', 2) + b'\xff\x00' + GOOD[18:], 'UTF-8|NUL'),
    (GOOD[:12] + struct.pack('<I', 12) + b'dsbeam_base!' + GOOD[28:], 'NUL'),
    (GOOD[:28] + struct.pack('<I', MAX_ENTRIES + 1) + GOOD[32:], 'entries'),
    (GOOD[:28] + struct.pack('<I', 2 ** 32 - 1) + GOOD[32:], 'entries'),
])
def test_malformed_fields_are_refused_naming_what_is_wrong(data, reason):
    with pytest.raises(ValueError, match=reason):
        decode(data)
