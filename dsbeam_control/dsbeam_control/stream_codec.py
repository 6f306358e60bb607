"""The serialized form of the two high-rate streams, read and written without message objects.

``sensor_msgs/JointState`` and ``dsbeam_msgs/RackCommand`` share one layout::

    std_msgs/Header header      (int32 sec, uint32 nanosec, string frame_id)
    string[]  name
    float64[] first             (position)
    float64[] second            (velocity)
    float64[] third             (effort, or acceleration)

rclpy turns a received message into Python objects field by field, and back when publishing;
for these six-rack messages that costs more than the whole control cycle around them (on this
machine about 125 us of a 180 us take; ``doc/performance.md``). The streams are therefore
taken raw and published raw, in the middleware's own encoding (OMG CDR, the plain
little- or big-endian encapsulation ROS 2 uses), by this module: a decode checks every length
against the bytes it has, and :func:`encode` writes byte for byte what rclpy's own serializer
writes (``test_stream_codec.py`` holds the two against each other).

No ROS import: bytes in, numbers out.
"""

import struct

import numpy as np

_ENCAPSULATIONS = {b'\x00\x01': '<', b'\x00\x00': '>'}   # CDR_LE, CDR_BE (plain CDR)
_LE_HEADER = b'\x00\x01\x00\x00'
MAX_ENTRIES = 4096       # longest name list or array a stream message may carry here


class StreamMessage:
    """A decoded stream message: stamp, frame, names and three float64 arrays.

    Attributes
    ----------
    sec, nanosec : int
        The header stamp.
    frame_id : str
    name : list of str
    first, second, third : ndarray of float64, read-only views of the message's bytes
        position, velocity, and effort (JointState) or acceleration (RackCommand).
    """

    __slots__ = ('sec', 'nanosec', 'frame_id', 'name', 'first', 'second', 'third')

    def __init__(self, sec, nanosec, frame_id, name, first, second, third):
        self.sec, self.nanosec, self.frame_id, self.name = sec, nanosec, frame_id, name
        self.first, self.second, self.third = first, second, third

    @property
    def stamp(self):
        """The header stamp [s] (float)."""
        return self.sec + 1e-9 * self.nanosec


class _Reader:
    """Bounds-checked reads of a CDR buffer; offsets align relative to the payload start."""

    def __init__(self, data, order):
        self.data, self.order, self.pos = data, order, 4

    def align(self, size):
        self.pos += (-(self.pos - 4)) % size

    def need(self, size, what):
        if self.pos + size > len(self.data):
            raise ValueError('stream message cut short: %s needs %d bytes at offset %d, the '
                             'message has %d' % (what, size, self.pos, len(self.data)))

    def uint32(self, what):
        self.align(4)
        self.need(4, what)
        value = struct.unpack_from(self.order + 'I', self.data, self.pos)[0]
        self.pos += 4
        return value

    def count(self, what):
        n = self.uint32(what)
        if n > MAX_ENTRIES:
            raise ValueError('stream message %s has %d entries (at most %d allowed)'
                             % (what, n, MAX_ENTRIES))
        return n

    def string(self, what):
        size = self.uint32(what)
        if size == 0:
            raise ValueError('stream message %s: a CDR string holds at least its NUL' % what)
        self.need(size, what)
        raw = self.data[self.pos:self.pos + size]
        self.pos += size
        if raw[-1:] != b'\x00':
            raise ValueError('stream message %s is not NUL-terminated' % what)
        try:
            return raw[:-1].decode('utf-8')
        except UnicodeDecodeError:
            raise ValueError('stream message %s is not UTF-8' % what) from None

    def doubles(self, what):
        n = self.count(what)
        if n == 0:
            return np.zeros(0)
        self.align(8)
        self.need(8 * n, what)
        values = np.frombuffer(self.data, dtype=self.order + 'f8', count=n, offset=self.pos)
        self.pos += 8 * n
        return values if self.order == '<' else values.astype(float)


class Decoder:
    """Decodes stream messages, parsing a writer's frame and names only once.

    They are the same in every message of a stream: later messages only compare them.
    Calling it decodes the bytes of a JointState or RackCommand (see the module docstring) into
    a :class:`StreamMessage`. Raises ValueError naming what is wrong: an unknown
    encapsulation, a length beyond the bytes, more than MAX_ENTRIES entries, a string without
    its NUL or not UTF-8.
    """

    def __init__(self):
        self._known = None      # (encapsulation and frame-and-names bytes, frame_id, names)
        self._last = None       # (the last message's bytes, its StreamMessage)

    def __call__(self, data):
        """The :class:`StreamMessage` in ``data`` (bytes)."""
        data = bytes(data)
        if len(data) < 12:
            raise ValueError('stream message of %d bytes: shorter than the encapsulation and '
                             'a stamp (12 bytes)' % len(data))
        order = _ENCAPSULATIONS.get(data[:2])
        if order is None:
            raise ValueError('stream message: encapsulation %r is not plain CDR (00 00 or 00 '
                             '01)' % data[:2].hex())
        sec, nanosec = struct.unpack_from(order + 'iI', data, 4)
        last = self._last
        if (last is not None and len(data) == len(last[0]) and data[:4] == last[0][:4]
                and data[12:] == last[0][12:]):
            # The message before, newly stamped (a holding stream): its arrays are read-only
            # views of bytes equal to these, so they are shared, not read again.
            m = last[1]
            return StreamMessage(sec, nanosec, m.frame_id, list(m.name), m.first, m.second,
                                 m.third)
        message = self._decode(data, order, sec, nanosec)
        if message.first.flags.writeable:     # big-endian: converted copies, not views
            self._last = None
        else:
            self._last = (data, message)
        return message

    def _decode(self, data, order, sec, nanosec):
        r = _Reader(data, order)
        known = self._known
        if known is not None and data[:2] == known[0][:2] and data.startswith(known[0][2:], 12):
            frame_id, names = known[1], known[2]
            r.pos = 10 + len(known[0])
        else:
            r.pos = 12
            frame_id = r.string('header frame_id')
            names = [r.string('name %d' % k) for k in range(r.count('name'))]
            self._known = (data[:2] + data[12:r.pos], frame_id, names)
        return StreamMessage(sec, nanosec, frame_id, list(names), r.doubles('first array'),
                             r.doubles('second array'), r.doubles('third array'))


def decode(data):
    """Decode one stream message (see :class:`Decoder`)."""
    return Decoder()(data)


def _string(text):
    raw = text.encode('utf-8') + b'\x00'
    return struct.pack('<I', len(raw)) + raw


def _pad(buffer, size):
    """Zero bytes that align the next field of ``buffer`` (bytes so far) to ``size``."""
    return b'\x00' * ((-(len(buffer) - 4)) % size)


class Encoder:
    """Writes stream messages with a fixed frame and name list (little-endian CDR).

    Parameters
    ----------
    frame_id : str
    names : sequence of str

    :meth:`encode` takes the stamp and the three arrays; the frame and names are encoded once.
    """

    def __init__(self, frame_id, names):
        self.names = list(names)
        head = _LE_HEADER + b'\x00' * 8 + _string(frame_id)
        head += _pad(head, 4) + struct.pack('<I', len(self.names))
        for name in self.names:
            head += _pad(head, 4) + _string(name)
        self._head = head
        self._layouts = {}   # array lengths -> (template bytearray, offset of each array)

    def encode(self, sec, nanosec, first, second, third):
        """The message bytes for stamp (sec, nanosec) and three float64 sequences."""
        arrays = [np.ascontiguousarray(v, dtype='<f8') for v in (first, second, third)]
        sizes = (arrays[0].size, arrays[1].size, arrays[2].size)
        layout = self._layouts.get(sizes)
        if layout is None:
            # Lengths not seen before: the layout once, field by field; from then on a
            # message of these lengths is the template with its stamp and values written in.
            if len(self._layouts) >= 8:      # a caller whose lengths keep changing
                self._layouts.clear()
            layout = self._layouts[sizes] = self._layout(sizes)
        data, offsets = layout
        struct.pack_into('<iI', data, 4, sec, nanosec)
        for a, offset in zip(arrays, offsets, strict=True):
            data[offset:offset + 8 * a.size] = a.tobytes()
        return bytes(data)

    def _layout(self, sizes):
        """(template bytearray with zero stamp and values, offset of each array's values)."""
        parts, offsets = [self._head], []
        size = len(self._head)
        for n in sizes:
            count = b'\x00' * ((-(size - 4)) % 4) + struct.pack('<I', n)
            size += len(count)
            if n:
                align = (-(size - 4)) % 8
                count += b'\x00' * align
                size += align
            parts.append(count)
            offsets.append(size)
            parts.append(b'\x00' * (8 * n))
            size += 8 * n
        return bytearray(b''.join(parts)), offsets
