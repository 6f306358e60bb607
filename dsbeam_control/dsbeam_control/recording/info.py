"""``dsbeam bag info DIR``: what a bag holds, read the way rosbag2 reads it (rosbags)."""

import json
from pathlib import Path

from rosbags.rosbag2 import Reader, ReaderError
from ruamel.yaml import YAML

from .bag import BagError, open_parts, read_custom_data
from .verify import scan_file


def _files(path):
    with open(path / 'metadata.yaml', encoding='utf-8') as f:
        meta = YAML(typ='safe').load(f)['rosbag2_bagfile_information']
    return list(meta.get('relative_file_paths', []))


def damaged_files(path, names):
    """[{file, damage, summary}] of the files ``names`` in ``path`` that are not sound.

    The summaries can read while a chunk is damaged: every chunk of every file is checked.
    """
    damaged = []
    for name in names:
        try:
            scan = scan_file(Path(path) / name)
        except OSError as exc:
            damaged.append({'file': name, 'damage': [{'what': 'the file', 'reason': str(exc)}]})
            continue
        if not scan.sound:
            damaged.append({'file': name, 'damage': scan.lost_by_topic(),
                            'summary': scan.summary_problem})
    return damaged


def bag_info(path):
    """Files, duration and, per topic, type, count and mean rate of the bag folder ``path``.

    Raises ``BagError`` with the reason (and ``dsbeam bag repair`` when that would help) for a
    folder rosbags cannot open.
    """
    path = Path(path)
    if not (path / 'metadata.yaml').is_file():
        raise BagError('%s: no metadata.yaml (not a bag, or a recording killed before its first '
                       'file closed: dsbeam bag repair %s)' % (path, path))
    try:
        with Reader(path) as reader:
            duration = reader.duration * 1e-9
            topics = {c.topic: {'type': c.msgtype, 'count': c.msgcount,
                                'rate': c.msgcount / duration if duration > 0 else 0.0,
                                'type_hash': c.digest}
                      for c in reader.connections}
            info = {'path': str(path), 'files': _files(path),
                    'start': reader.start_time * 1e-9, 'duration': duration,
                    'message_count': reader.message_count, 'topics': topics}
    except ReaderError as exc:
        raise BagError('%s: %s (dsbeam bag repair %s)' % (path, exc, path)) from None
    except Exception as exc:  # noqa: BLE001 - a storage library's error: one line, not a trace
        raise BagError('%s: unreadable (%s: %s); dsbeam bag repair %s' % (
            path, type(exc).__name__, str(exc).strip().splitlines()[0] if str(exc).strip()
            else '', path)) from None
    damaged = damaged_files(path, info['files'])
    if damaged:
        info['damaged'] = damaged         # dsbeam bag repair keeps what reads, says the rest
    custom = read_custom_data(path)
    # A bag says what it lacks: dsbeam's recorder writes its losses into custom_data; a bag
    # recorded by something else says nothing of them ('complete' is then unknown: None).
    complete = custom.get('dsbeam.complete')
    info['complete'] = None if complete is None else complete == 'true'
    try:
        info['losses'] = json.loads(custom.get('dsbeam.losses', '{}'))
    except ValueError:
        info['losses'] = {'unreadable': custom.get('dsbeam.losses')}
    for key in ('dsbeam.stopped', 'dsbeam.repaired'):
        if key in custom:
            info[key.split('.', 1)[1]] = custom[key]
    unfinished = [str(p) for _, p in open_parts(path)]
    if unfinished:
        info['unfinished'] = unfinished    # a killed recorder's open file: repair adds it
    if unfinished or damaged:
        info['complete'] = False
    return info
