"""An MCAP file read record by record: what is sound, what is damaged, which messages are lost.

``scan_file`` walks the data section itself (opcode, length, content) instead of trusting the
summary, so every chunk is checked: its framing, its decompression, the CRC of its records
(when the writer stored one; ``mcap_file.McapPart`` does) and the framing of the records inside.
A damaged chunk is skipped and reported with its log-time range and, from the message indexes
that follow it, how many messages of each channel it held; the walk then goes on with the next
record. Where the framing itself is broken (a flipped length, a truncation), it looks for the
next chunk that reads whole and goes on from there. The summary is checked too (readable, and
counting what the data section holds): a file whose summary is damaged reads wrongly with an
indexed reader even when every message is sound.

No storage library's exception leaves this module: each becomes a line in ``damage``.
"""

import dataclasses
import errno
import io
import os
import struct

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, MessageIndex, Schema
from mcap.stream_reader import breakup_chunk

MAX_FILE_BYTES = 4 << 30            # 4 GiB; a 30 s file of the stack is a few MiB
MAGIC = b'\x89MCAP0\r\n'
_KNOWN = frozenset(int(op) for op in Opcode)
_RECORD_HEAD = 9                    # opcode (1 byte) and content length (uint64)


@dataclasses.dataclass
class Damage:
    """One unreadable stretch of a file.

    ``start_ns``/``end_ns``: the log times it covered (None: unknown); ``lost``: messages
    lost per channel id (None: unknown, the framing was broken there).
    """

    what: str
    reason: str
    start_ns: int = None
    end_ns: int = None
    lost: dict = None


@dataclasses.dataclass
class FileScan:
    """What :func:`scan_file` found in one file."""

    path: object
    schemas: dict
    channels: dict
    messages: list                   # [(channel id, log time [ns], data)] in file order
    damage: list
    ended_cleanly: bool              # the data section ended (DataEnd), not cut off
    summary_problem: str             # '' when the summary reads and agrees
    index_problem: str = ''          # '' when every message index agrees with its chunk

    @property
    def sound(self):
        """Nothing damaged, nothing cut off, indexes and summary agree: no repair needed."""
        return (not self.damage and self.ended_cleanly and not self.summary_problem
                and not self.index_problem)

    def lost_by_topic(self):
        """[{what, reason, start_ns, end_ns, lost: {topic: n} or 'unknown'}] of the damage."""
        out = []
        for d in self.damage:
            lost = 'unknown' if d.lost is None else {
                self._topic(cid): n for cid, n in sorted(d.lost.items())}
            out.append({'what': d.what, 'reason': d.reason, 'start_ns': d.start_ns,
                        'end_ns': d.end_ns, 'lost': lost})
        return out

    def _topic(self, cid):
        channel = self.channels.get(cid)
        return channel.topic if channel is not None else 'channel %d' % cid


def _read(cls, content):
    stream = ReadDataStream(io.BytesIO(content))
    return cls.read(stream, len(content)) if cls is Message else cls.read(stream)


def _record_at(data, p):
    """(opcode, content, end) of the record at ``p``, or None where its framing is broken."""
    if p + _RECORD_HEAD > len(data):
        return None
    op = data[p]
    (length,) = struct.unpack_from('<Q', data, p + 1)
    end = p + _RECORD_HEAD + length
    if op not in _KNOWN or end > len(data):
        return None
    return op, data[p + _RECORD_HEAD:end], end


def _open_chunk(content):
    """(Chunk, its inner records) or raise: decompression, CRC and inner framing checked."""
    chunk = _read(Chunk, content)
    return chunk, breakup_chunk(chunk, validate_crc=True)


def _next_sound_chunk(data, start):
    """The position of the next chunk at or after ``start`` that reads whole, or None."""
    p = data.find(bytes([Opcode.CHUNK]), start)
    while p != -1:
        record = _record_at(data, p)
        if record is not None and record[0] == Opcode.CHUNK:
            try:
                _open_chunk(record[1])
                return p
            except Exception:  # noqa: BLE001 - not a chunk after all: look further
                pass
        p = data.find(bytes([Opcode.CHUNK]), p + 1)
    return None


def _collect(record, scan):
    if isinstance(record, Schema):
        scan.schemas[record.id] = record
    elif isinstance(record, Channel):
        scan.channels[record.id] = record
    elif isinstance(record, Message):
        scan.messages.append((record.channel_id, record.log_time, record.data))


def _last_time(scan):
    return max((m[1] for m in scan.messages), default=None)


def _problem(exc):
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ''
    return '%s: %s' % (type(exc).__name__, text) if text else type(exc).__name__


def scan_file(path):
    """Read the MCAP file ``path`` whole and check it; return a :class:`FileScan`.

    Raises ``OSError`` when the file cannot be read at all, or is larger than MAX_FILE_BYTES
    (the walk and a repair hold the file in memory; the recorder's files are far smaller).
    """
    size = os.path.getsize(path)
    if size > MAX_FILE_BYTES:
        raise OSError(errno.EFBIG, 'larger than %d GiB (%d bytes): not checked; split it first'
                      % (MAX_FILE_BYTES >> 30, size), str(path))
    with open(path, 'rb') as f:
        data = f.read()
    scan = _Walk(path, data).run()
    scan.summary_problem = _summary_problem(path, scan)
    return scan


class _Walk:
    """One pass over a file's data section, record by record (see the module docstring)."""

    def __init__(self, path, data):
        self.data = data
        self.scan = FileScan(path, {}, {}, [], [], False, '')
        self.chunks = 0
        self.pending = None     # a damaged chunk whose message indexes may follow
        self.counts = {}        # messages per channel of the last sound chunk

    def run(self):
        scan, data = self.scan, self.data
        if data[:len(MAGIC)] == MAGIC:
            p = len(MAGIC)
        else:
            scan.damage.append(Damage('the file header', 'no MCAP magic at the start'))
            p = _next_sound_chunk(data, 0)
        while p is not None and p < len(data) and not scan.ended_cleanly:
            record = _record_at(data, p)
            if record is None:
                p = self.broken_framing(p)
                continue
            op, content, end = record
            handler = {Opcode.CHUNK: self.chunk, Opcode.MESSAGE_INDEX: self.message_index,
                       Opcode.SCHEMA: self.record, Opcode.CHANNEL: self.record,
                       Opcode.MESSAGE: self.record, Opcode.DATA_END: self.data_end}.get(op)
            if handler is not None:
                handler(op, content, p)
            p = end
        for d in scan.damage:          # a damaged chunk with no readable message index
            if d.lost == {}:
                d.lost = None
        if not scan.ended_cleanly and not (scan.damage and scan.damage[-1].what.endswith(
                'the end')):
            # Cut off at a record boundary: what the writer still held (its open chunk) is lost.
            scan.damage.append(Damage('the end of the file', 'cut off after its last complete '
                                      'record (the writer was killed?)', _last_time(scan)))
        return scan

    def broken_framing(self, p):
        """Find the next chunk that reads whole; what lies between is lost. Its position."""
        again = _next_sound_chunk(self.data, p + 1)
        self.scan.damage.append(Damage(
            'bytes %d to %s' % (p, 'the end' if again is None else again),
            'cut off in a record' if again is None else 'the record framing is broken',
            _last_time(self.scan)))
        self.pending = None
        return again

    def chunk(self, op, content, p):
        self.chunks += 1
        try:
            _, inner = _open_chunk(content)
        except Exception as exc:  # noqa: BLE001 - any decompression, CRC or framing error
            try:
                head = _read(Chunk, content)
                start, stop = head.message_start_time, head.message_end_time
            except Exception:  # noqa: BLE001 - even the chunk's header is unreadable
                start = stop = None
            self.pending = Damage('chunk %d (byte %d)' % (self.chunks, p), _problem(exc),
                                  start, stop, {})
            self.scan.damage.append(self.pending)
            return
        self.pending, self.counts = None, {}
        for record in inner:
            _collect(record, self.scan)
            if isinstance(record, Message):
                self.counts[record.channel_id] = self.counts.get(record.channel_id, 0) + 1

    def message_index(self, op, content, p):
        try:
            index = _read(MessageIndex, content)
        except Exception as exc:  # noqa: BLE001 - a damaged index: its counts stay unknown
            if self.pending is not None:
                self.pending.lost, self.pending = None, None
            else:
                self.index_problem('a message index at byte %d is unreadable (%s)'
                                   % (p, _problem(exc)))
            return
        if self.pending is not None:
            self.pending.lost[index.channel_id] = len(index.records)
        elif len(index.records) != self.counts.get(index.channel_id, 0):
            self.index_problem('the message index at byte %d counts %d messages of channel %d, '
                               'its chunk holds %d' % (p, len(index.records), index.channel_id,
                                                       self.counts.get(index.channel_id, 0)))

    def index_problem(self, text):
        if not self.scan.index_problem:
            self.scan.index_problem = text

    def record(self, op, content, p):
        self.pending = None
        try:
            _collect(_read({Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                            Opcode.MESSAGE: Message}[op], content), self.scan)
        except Exception as exc:  # noqa: BLE001 - a damaged record outside any chunk
            self.scan.damage.append(Damage('a record at byte %d' % p, _problem(exc)))

    def data_end(self, op, content, p):
        self.scan.ended_cleanly = True


def _summary_problem(path, scan):
    """Why the file's summary cannot be trusted, or '' (it reads and counts the messages)."""
    if not scan.ended_cleanly:
        return 'no summary: the file was cut off before its end'
    try:
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
    except Exception as exc:  # noqa: BLE001 - mcap raises several classes for a broken file
        return 'the summary is unreadable (%s)' % _problem(exc)
    if summary is None or summary.statistics is None:
        return 'the summary has no statistics'
    # The summary repeats every schema and channel: those of a damaged chunk are known still.
    for sid, schema in summary.schemas.items():
        scan.schemas.setdefault(sid, schema)
    for cid, channel in summary.channels.items():
        scan.channels.setdefault(cid, channel)
    if not scan.damage and summary.statistics.message_count != len(scan.messages):
        return 'the summary counts %d messages, the data section holds %d' % (
            summary.statistics.message_count, len(scan.messages))
    return ''
