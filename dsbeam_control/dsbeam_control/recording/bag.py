"""A rosbag2 bag written in MCAP files of bounded duration, and its ``metadata.yaml``.

Layout (what ``ros2 bag record -s mcap`` writes, format version 9): a folder ``NAME`` holding
``NAME_0.mcap``, ``NAME_1.mcap``, ... and ``metadata.yaml``. Each file is written by the
official mcap writer (``mcap_file.McapPart``: schemas, channels with the offered QoS, zstd
chunks of about 1 MiB with CRCs, summary and index) in a subfolder ``NAME_N/`` while it is
open, and moved up when it closes, after which
``metadata.yaml`` is rewritten from every closed file. A recorder killed with SIGKILL so leaves
every closed file listed, and an open one whose complete chunks ``repair`` recovers: at most one
file's last chunk (a few seconds) is lost.
"""

import os
import re
import shutil
from pathlib import Path

import yaml
from mcap.reader import make_reader
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from ruamel.yaml import YAML

from .mcap_file import McapPart
from .types import definition
from .verify import scan_file

_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
BAG_VERSION = 9
DEFAULT_SPLIT_SECONDS = 30.0
MIN_SPLIT_SECONDS = 1.0


class BagError(ValueError):
    """A bag folder that cannot be written, read or repaired as asked."""


def part_name(bag, index):
    """The name of file ``index`` of the bag folder named ``bag`` (rosbag2's ``NAME_N``)."""
    return '%s_%d' % (bag, index)


_INDEX = re.compile(r'_(\d+)$')


def _part_index(stem):
    """The N of a ``..._N`` file or folder name (rosbag2's split suffix), or -1."""
    m = _INDEX.search(stem)
    return int(m.group(1)) if m else -1


def closed_parts(path):
    """[(index, Path)] of the bag folder's ``.mcap`` files, ordered by their ``_N`` suffix.

    Every ``.mcap`` file directly in the folder, whatever its name: a bag folder renamed or
    copied keeps its files' names (rosbag2 names them by ``relative_file_paths``).
    """
    path = Path(path)
    found = [(_part_index(p.stem), p) for p in path.iterdir()
             if p.suffix == '.mcap' and p.is_file()]
    return sorted(found, key=lambda item: (item[0], item[1].name))


def open_parts(path):
    """[(index, Path)] of files still in a subfolder ``X/X.mcap`` (open, or killed)."""
    path = Path(path)
    found = []
    for sub in path.iterdir():
        if sub.is_dir() and not sub.name.startswith('.') and (
                sub / (sub.name + '.mcap')).is_file():
            found.append((_part_index(sub.name), sub / (sub.name + '.mcap')))
    return sorted(found, key=lambda item: (item[0], item[1].name))


class SplitBagWriter:
    """Write raw (CDR) messages to a rosbag2 bag, a new MCAP file every ``split_seconds``.

    Parameters
    ----------
    path : str or Path
        The bag folder; it must not exist or be empty.
    split_seconds : float
        Longest span of receive times [s] in one file (>= 1): what a SIGKILL can cost at most
        before ``repair``, and after it about one chunk.
    """

    def __init__(self, path, split_seconds=DEFAULT_SPLIT_SECONDS):
        path = Path(path)
        if not (MIN_SPLIT_SECONDS <= split_seconds < 1e6):
            raise BagError('split_seconds must be in [%g, 1e6) s, got %r' % (
                MIN_SPLIT_SECONDS, split_seconds))
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise BagError('%s exists and is not an empty folder: a bag is written to a new '
                           'one' % path)
        path.mkdir(parents=True, exist_ok=True)
        self.custom_data = {}         # more of metadata.yaml's custom_data (the recorder's)
        write_metadata(path)          # an empty bag until the first file closes
        self.path = path
        self.failure = None           # why the bag could not be written on, once it could not
        self.not_written = 0          # messages handed in after that
        self.split_ns = int(split_seconds * 1e9)
        self.message_count = 0
        self._topics = {}             # topic -> (message type, [Qos])
        self._summaries = []          # file_summary of each closed part
        self._writer = None           # the open part's McapPart
        self._folder = None           # and its NAME_N/ folder
        self._connections = {}
        self._part_start = 0
        self._next_index = 0

    def add_topic(self, topic, msgtype, qos=()):
        """Record ``topic`` of ``msgtype`` (``pkg/msg/Name``) offered with ``qos`` (rosbags Qos).

        Raises ``UnknownTypeError`` for a type without a definition here.
        """
        definition(msgtype)
        self._topics[topic] = (msgtype, list(qos))
        if self._writer is not None:
            self._connect(topic)

    @property
    def topics(self):
        """The topics being recorded, as {topic: message type}."""
        return {t: m for t, (m, _) in self._topics.items()}

    def write(self, topic, timestamp, data):
        """Append the serialized ``data`` of ``topic`` received at ``timestamp`` [ns].

        Returns whether it was written: once a file could not be written (``failure`` says
        why), nothing more is, and the messages handed in are counted in ``not_written``.
        """
        if self.failure is None:
            try:
                if self._writer is None or timestamp - self._part_start >= self.split_ns:
                    self._start_part(timestamp)
                self._writer.write(self._connections[topic], timestamp, data)
                self.message_count += 1
                return True
            except OSError as exc:
                self._fail(exc)
        self.not_written += 1
        return False

    def close(self):
        """Close the open file and write the final ``metadata.yaml``."""
        if self.failure is not None:
            return
        try:
            self._close_part()
        except OSError as exc:
            self._fail(exc)

    def _start_part(self, timestamp):
        self._close_part()
        name = part_name(self.path.name, self._next_index)
        self._next_index += 1
        self._folder = self.path / name   # from here on, a failure has this part to clean up
        self._folder.mkdir()
        self._writer = McapPart(self._folder / (name + '.mcap'))
        self._connections, self._part_start = {}, timestamp
        for topic in self._topics:
            self._connect(topic)

    def _fail(self, exc):
        """Stop writing after ``exc``: keep the closed files, the open one only if it holds data.

        The open file cannot get its summary (no space, or past the file size limit): what it
        holds up to its last complete chunk stays in its ``NAME_N/`` folder for ``repair``,
        and a file without one complete message is removed, folder and all.
        """
        writer, folder, self._writer, self._folder = self._writer, self._folder, None, None
        where = '' if folder is None else ' %s' % folder.name
        self.failure = 'writing the bag%s failed (%s); the closed files are kept' % (
            where, exc.strerror or exc)
        if writer is not None:
            writer.abandon()
        if folder is not None:
            if not part_has_messages(folder):
                shutil.rmtree(folder, ignore_errors=True)
            else:
                self.failure += '; the unfinished one holds complete chunks: dsbeam bag repair'
        self.custom_data['dsbeam.complete'] = 'false'
        self.custom_data['dsbeam.stopped'] = self.failure
        try:
            write_metadata(self.path, self.custom_data, self._summaries)
        except OSError:
            pass   # no room even for metadata.yaml: the previous one still lists every file

    def _connect(self, topic):
        msgtype, qos = self._topics[topic]
        self._connections[topic] = self._writer.add_channel(topic, msgtype, qos)

    def _close_part(self):
        if self._writer is None:
            return
        self._writer.close()   # on OSError: still this part's writer, for _fail to clean up
        folder, self._writer, self._folder = self._folder, None, None
        self._summaries.append(file_summary(finish_part(folder)))
        write_metadata(self.path, self.custom_data, self._summaries)


def part_has_messages(folder):
    """Whether the open part in ``folder`` (``NAME_N/``) holds at least one complete message."""
    file = Path(folder) / (Path(folder).name + '.mcap')
    try:
        return file.is_file() and bool(scan_file(file).messages)
    except OSError:
        return False


def finish_part(folder):
    """Move ``NAME_N/NAME_N.mcap`` up into the bag folder and remove the subfolder."""
    folder = Path(folder)
    target = folder.parent / (folder.name + '.mcap')
    os.replace(folder / target.name, target)
    shutil.rmtree(folder)
    return target


def file_summary(path):
    """Topics, counts and times of one closed MCAP file, from its summary section.

    Returns ``{'path', 'start', 'end', 'count', 'topics': {topic: {type, qos, count}}}``
    (times in ns). Raises ``BagError`` when the file has no readable summary (a killed file).
    """
    try:
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
    except Exception as exc:  # noqa: BLE001 - mcap raises several classes for a broken file
        raise BagError('%s: no readable MCAP summary (%s: %s); run dsbeam bag repair' % (
            path, type(exc).__name__, exc)) from None
    if summary is None or summary.statistics is None:
        raise BagError('%s: no MCAP summary or statistics; run dsbeam bag repair' % path)
    stats = summary.statistics
    topics = {}
    for cid, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        entry = topics.setdefault(channel.topic, {
            'type': schema.name if schema else '', 'count': 0,
            'qos': channel.metadata.get('offered_qos_profiles', '')})
        entry['count'] += stats.channel_message_counts.get(cid, 0)
    return {'path': Path(path), 'start': stats.message_start_time,
            'end': stats.message_end_time, 'count': stats.message_count, 'topics': topics}


def read_custom_data(path):
    """The ``custom_data`` of the bag folder's ``metadata.yaml`` ({} when it has none)."""
    try:
        with open(Path(path) / 'metadata.yaml', encoding='utf-8') as f:
            meta = YAML(typ='safe').load(f)['rosbag2_bagfile_information']
    except (OSError, KeyError, TypeError, ValueError):
        return {}
    custom = meta.get('custom_data') or {}
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def write_metadata(path, custom_data=None, summaries=None):
    """Write ``metadata.yaml`` of the bag folder from its closed files; return the dict.

    ``custom_data`` ({str: str}) goes into rosbag2's ``custom_data`` beside ``recorded_by``.
    ``summaries``: the ``file_summary`` of every closed file, when the caller keeps them (the
    recorder: reading every file again at each split cost O(files) per split).
    """
    path = Path(path)
    if summaries is None:
        summaries = [file_summary(p) for _, p in closed_parts(path)]
    files = sorted((f for f in summaries if f['count'] > 0),
                   key=lambda f: (f['start'], f['path'].name))
    start = min((f['start'] for f in files), default=0)
    end = max((f['end'] for f in files), default=0)
    topics = {}
    for f in files:
        for name, t in f['topics'].items():
            entry = topics.setdefault(name, dict(t, count=0))
            entry['count'] += t['count']
    info = {
        'version': BAG_VERSION,
        'storage_identifier': 'mcap',
        'relative_file_paths': [f['path'].name for f in files],
        'duration': {'nanoseconds': end - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f['count'] for f in files),
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': name, 'type': t['type'], 'serialization_format': 'cdr',
                'offered_qos_profiles': dump_qos_v9(parse_qos(t['qos'])) if t['qos'] else [],
                'type_description_hash': definition(t['type'])[1]},
             'message_count': t['count']}
            for name, t in sorted(topics.items())],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': f['path'].name,
                   'starting_time': {'nanoseconds_since_epoch': f['start']},
                   'duration': {'nanoseconds': f['end'] - f['start']},
                   'message_count': f['count']} for f in files],
        'custom_data': {'recorded_by': 'dsbeam record', **(custom_data or {})},
        'ros_distro': 'jazzy',
    }
    tmp = path / 'metadata.yaml.tmp'
    try:
        with open(tmp, 'w', encoding='utf-8') as f:
            # libyaml's emitter: ruamel's pure-Python one is 12 times slower (73 ms for 120
            # files, record_load_benchmark.py), on the recorder's executor at every split.
            yaml.dump({'rosbag2_bagfile_information': info}, f, Dumper=_DUMPER,
                      default_flow_style=False, sort_keys=False)
    except OSError:
        tmp.unlink(missing_ok=True)    # the previous metadata.yaml stays whole
        raise
    os.replace(tmp, path / 'metadata.yaml')
    return info
