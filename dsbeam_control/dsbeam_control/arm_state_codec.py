"""``dsbeam_msgs/ArmState`` written as CDR bytes from an arm snapshot, without message objects.

Both nodes publish an ArmState at 50 Hz while the arm moves. Built as a message (nested
Header, ArmConfiguration, Pose, Vector3 objects, each setter checking its value) and then
converted by rclpy's serializer, one cost more than the estimate behind it
(``doc/performance.md``). :class:`ArmStateEncoder` writes the same bytes directly, in the
plain little-endian CDR encapsulation ROS 2 uses (``stream_codec.py`` does so for the two
streams); ``test_arm_state_codec.py`` holds them byte for byte against rclpy's serializer.
A state published again unchanged (the arm at rest) is its bytes with the new stamp written in.

The angles of the message are evaluated here in float arithmetic (the closed forms of
:meth:`ArmSnapshot.angles`; a few numpy calls each cost more than the whole formula).

No ROS import: a snapshot in, bytes out.
"""

import math
import struct

from .kinematics import RACK_NAMES

FRAME = 'dsbeam_base'
_LE_HEADER = b'\x00\x01\x00\x00'
_STAMP = struct.Struct('<iI')


class _Writer:
    """Appends CDR fields to a buffer; alignment is relative to the payload (after 4 bytes).

    Notes where each run of doubles starts, and its length, in ``runs`` (offset, count).
    """

    def __init__(self):
        self.buf = bytearray(_LE_HEADER)
        self.runs = []

    def align(self, size):
        pad = (-(len(self.buf) - 4)) % size
        if pad:
            self.buf += b'\x00' * pad

    def doubles(self, values):
        """Fixed-size float64 fields (consecutive: one alignment)."""
        self.align(8)
        self.runs.append((len(self.buf), len(values)))
        self.buf += struct.pack('<%dd' % len(values), *values)

    def double_sequence(self, values):
        self.align(4)
        self.buf += struct.pack('<I', len(values))
        if values:
            self.doubles(values)
        else:
            self.runs.append((len(self.buf), 0))

    def string(self, text):
        raw = text.encode('utf-8') + b'\x00'
        self.align(4)
        self.buf += struct.pack('<I', len(raw))
        self.buf += raw

    def strings(self, texts):
        self.align(4)
        self.buf += struct.pack('<I', len(texts))
        for text in texts:
            self.string(text)

    def boolean(self, value):
        self.buf += b'\x01' if value else b'\x00'


def arm_state_angles(x, tip_position):
    """The angle fields of an ArmState, in floats (the closed forms of ArmSnapshot.angles).

    Parameters
    ----------
    x : sequence of float (5,)
        Configuration [L, ax, ay, bx, by] (L >= 0).
    tip_position : sequence of float (3,)
        Tip position [m].

    Returns
    -------
    tip_angle, mean_angle : tuple (2,)
        U = int u ds and U - V / L over [0, L] [rad].
    direction : tuple (3,)
        Unit direction of the line through the base the tip stays on: R(U - V / L) e_z.
    offset : float
        Distance of the tip from that line [m].
    """
    length, ax, ay, bx, by = (float(v) for v in x)
    l2 = length * length
    u = (ax * length + bx * l2 / 2, ay * length + by * l2 / 2)
    # U - V / L with V = a L^2 / 2 + b L^3 / 3, without the division: defined at L = 0 too
    # (the fully retracted arm: 0, the limit).
    m = (ax * length / 2 + bx * l2 / 6, ay * length / 2 + by * l2 / 6)
    # exp of the rotation vector (mx, my, 0) applied to e_z: (my, -mx) sinc|m|, cos|m|.
    angle = math.hypot(m[0], m[1])
    sinc = math.sin(angle) / angle if angle > 1e-8 else 1.0 - angle * angle / 6
    direction = (m[1] * sinc, -m[0] * sinc, math.cos(angle))
    px, py, pz = (float(c) for c in tip_position)
    along = px * direction[0] + py * direction[1] + pz * direction[2]
    offset = math.sqrt((px - along * direction[0]) ** 2 + (py - along * direction[1]) ** 2
                       + (pz - along * direction[2]) ** 2)
    return u, m, direction, offset


def quaternion_floats(rot):
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (3, 3), in floats.

    The same branches as :func:`kinematics.so3.quaternion_from_matrix`.
    """
    r = [[float(c) for c in row] for row in rot]
    trace = r[0][0] + r[1][1] + r[2][2]
    if trace > 0:
        s = 2 * math.sqrt(trace + 1)
        q = [(r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s, s / 4]
    else:
        diagonal = [r[0][0], r[1][1], r[2][2]]
        i = diagonal.index(max(diagonal))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + r[i][i] - r[j][j] - r[k][k])
        q = [0.0, 0.0, 0.0, (r[k][j] - r[j][k]) / s]
        q[i] = s / 4
        q[j] = (r[j][i] + r[i][j]) / s
        q[k] = (r[k][i] + r[i][k]) / s
    norm = math.sqrt(sum(c * c for c in q))
    sign = 1.0 if q[3] >= 0 else -1.0
    return tuple(sign * c / norm for c in q)


class ArmStateEncoder:
    """The ArmState of the last snapshot as bytes; a new snapshot is encoded once.

    :meth:`encode` returns the bytes of ``snapshot`` stamped (sec, nanosec): the fields are
    written only when the snapshot is not the one encoded before (snapshots are replaced,
    never mutated), otherwise the stamp alone. A snapshot of the same layout as the one before
    (the same strings and sequence lengths: a moving arm's states) has only its doubles
    written into the bytes of the one before, at the places the full encoding noted.
    """

    def __init__(self, frame_id=FRAME):
        self.frame_id = frame_id
        self._snapshot = None
        self._buffer = None
        self._layout = None           # the layout key of _buffer
        self._runs = ()               # (offset, struct of the run) of each run of doubles

    def encode(self, snapshot, sec, nanosec):
        """The ArmState bytes of ``snapshot`` with header stamp (sec [s], nanosec [ns])."""
        if snapshot is not self._snapshot:
            groups = _double_groups(snapshot)
            layout = _layout(snapshot, self.frame_id)
            if layout == self._layout:
                buffer = self._buffer
                for (offset, run), values in zip(self._runs, groups, strict=True):
                    if run is not None:
                        run.pack_into(buffer, offset, *values)
            else:
                writer = _write(snapshot, groups, self.frame_id)
                self._buffer, self._layout = writer.buf, layout
                self._runs = tuple((offset, struct.Struct('<%dd' % n) if n else None)
                                   for offset, n in writer.runs)
            self._snapshot = snapshot
        _STAMP.pack_into(self._buffer, 4, sec, nanosec)
        return bytes(self._buffer)


def _layout(snapshot, frame_id):
    """What fixes where the doubles of a snapshot's ArmState lie: its strings and lengths."""
    return (frame_id, bool(snapshot.valid), '' if snapshot.valid else snapshot.message,
            snapshot.tier, snapshot.tier_reason, tuple(snapshot.ignored), len(snapshot.racks),
            len(snapshot.rack_strain), len(snapshot.tensions))


def _double_groups(snapshot):
    """The runs of doubles of a snapshot's ArmState, in the order of the message."""
    tip_angle, mean_angle, direction, offset = arm_state_angles(snapshot.x,
                                                                snapshot.tip_position)
    return ([float(v) for v in snapshot.x],                   # length, a[2], b[2]
            tip_angle + mean_angle,
            [float(c) for c in snapshot.tip_position] + list(
                quaternion_floats(snapshot.tip_rotation)),
            direction + (offset,),                            # mean_angle_line, offset
            [float(v) for v in snapshot.racks], [float(v) for v in snapshot.rack_strain],
            [float(v) for v in snapshot.tensions], [float(snapshot.residual)],
            [float(snapshot.bay_buckling)])


def encode_fields(snapshot, frame_id=FRAME):
    """A bytearray with the ArmState of ``snapshot`` (stamp zero: bytes 4 to 12)."""
    return _write(snapshot, _double_groups(snapshot), frame_id).buf


def _write(snapshot, groups, frame_id):
    """The _Writer that wrote the whole ArmState of ``snapshot`` (its doubles ``groups``)."""
    x, angles, pose, line, racks, strain, tensions, residual, buckling = groups
    w = _Writer()
    w.buf += b'\x00' * 8                       # header.stamp (sec, nanosec), written later
    w.string(frame_id)
    w.doubles(x)                               # configuration: length, a[2], b[2]
    w.doubles(angles)
    w.doubles(pose)
    w.doubles(line)                            # mean_angle_line, tip_line_offset
    w.strings(RACK_NAMES)
    for values in (racks, strain, tensions):
        w.double_sequence(values)
    w.doubles(residual)
    w.boolean(bool(snapshot.valid))
    w.string('' if snapshot.valid else snapshot.message)
    w.string(snapshot.tier)
    w.string(snapshot.tier_reason)
    w.strings(list(snapshot.ignored))
    w.doubles(buckling)
    return w
