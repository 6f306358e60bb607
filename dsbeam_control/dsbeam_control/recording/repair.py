"""``dsbeam bag repair DIR``: make a killed recording a complete rosbag2 bag again.

A recorder killed with SIGKILL leaves its open file in ``NAME_N/NAME_N.mcap`` with no summary,
no index and, after the last complete chunk, a truncated record; ``metadata.yaml`` lists only
the files closed before. Repair reads that file as a stream up to the truncation, keeps every
complete record (schemas, channels and messages of the complete chunks), writes them to a new
indexed file ``NAME_N.mcap`` with rosbags, and rewrites ``metadata.yaml`` from every file, so
that every reader (rosbags, mcap, rosbag2 in time order) opens the bag. A closed file whose
summary cannot be read is recovered the same way.
"""

import os
import shutil
import struct
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos

from .bag import (
    BAG_VERSION,
    BagError,
    closed_parts,
    file_summary,
    finish_part,
    open_parts,
    read_custom_data,
    write_metadata,
)
from .types import UnknownTypeError, definition

# What a record cut short by a kill raises while it is read or unpacked.
TRUNCATION = (McapError, EOFError, struct.error, ValueError)


def read_complete_records(path):
    """(schemas, channels, messages, whether the file ended cleanly) of an MCAP file.

    Every complete record up to the first truncated or broken one; ``messages`` is a list of
    (channel id, log time [ns], data).
    """
    schemas, channels, messages = {}, {}, []
    clean = True
    with open(path, 'rb') as f:
        try:
            for record in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append((record.channel_id, record.log_time, record.data))
        except TRUNCATION:
            clean = False
    return schemas, channels, messages, clean


def rewrite(source, folder):
    """Write the complete records of ``source`` as a new bag file in ``folder``.

    ``folder`` (``NAME_N``, must not exist) then holds ``NAME_N.mcap``, ready for
    ``finish_part``. Returns (messages kept, whether the source ended cleanly).
    """
    schemas, channels, messages, clean = read_complete_records(source)
    writer = Writer(folder, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    connections = {}
    for cid, channel in sorted(channels.items()):
        schema = schemas.get(channel.schema_id)
        if schema is None:
            continue
        try:
            _, digest = definition(schema.name)
        except UnknownTypeError:
            digest = 'RIHS01_' + '0' * 64     # the definition text below still reads it
        qos = channel.metadata.get('offered_qos_profiles', '')
        connections[cid] = writer.add_connection(
            channel.topic, schema.name, msgdef=schema.data.decode('utf-8'), rihs01=digest,
            offered_qos_profiles=parse_qos(qos) if qos else [])
    kept = 0
    for cid, stamp, data in sorted(messages, key=lambda m: m[1]):
        if cid in connections:
            writer.write(connections[cid], stamp, data)
            kept += 1
    writer.close()
    return kept, clean


def repair(path):
    """Repair the bag folder ``path``; return a report dict (what was recovered, the totals)."""
    path = Path(path)
    if not path.is_dir():
        raise BagError('%s is not a bag folder' % path)
    report = {'recovered_files': [], 'recovered_messages': 0}
    broken = list(open_parts(path))
    for index, file in closed_parts(path):
        try:
            file_summary(file)
        except BagError:
            broken.append((index, file))
    for _, file in broken:
        name = file.stem
        scratch = path / ('.repair_' + name)
        shutil.rmtree(scratch, ignore_errors=True)
        staging = scratch / name
        scratch.mkdir()
        kept, clean = rewrite(file, staging)
        # The original goes only once its records are safe in the new file.
        if file.parent != path:
            shutil.rmtree(file.parent)
        else:
            file.unlink()
        os.replace(staging, path / name)
        shutil.rmtree(scratch)
        finished = finish_part(path / name)
        if kept == 0:
            finished.unlink()
        report['recovered_files'].append({'file': finished.name, 'messages': kept,
                                          'truncated': not clean})
        report['recovered_messages'] += kept
    custom = read_custom_data(path)
    custom.pop('recorded_by', None)
    truncated = [f['file'] for f in report['recovered_files'] if f['truncated']]
    if truncated:
        # A killed file loses what it had not written out yet (its last, open chunk).
        custom['dsbeam.complete'] = 'false'
        custom['dsbeam.repaired'] = 'recovered up to the last complete chunk: %s' % ', '.join(
            truncated)
    info = write_metadata(path, custom)
    report.update(files=info['relative_file_paths'], message_count=info['message_count'],
                  duration=info['duration']['nanoseconds'] * 1e-9)
    return report
