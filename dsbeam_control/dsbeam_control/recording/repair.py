"""``dsbeam bag repair DIR``: make a killed or damaged recording a complete rosbag2 bag again.

Every file of the folder is checked chunk by chunk (``verify.scan_file``): the ``.mcap`` files
in it (whatever their names: a renamed or copied folder keeps them), the open file of a killed
recorder in its subfolder ``X/X.mcap``, and every file ``metadata.yaml`` lists. A sound file is
kept as it is. Any other is rewritten from what reads whole (``mcap_file.McapPart``, in log-time
order, with CRCs) under its own name in the folder, and what could not be read is reported: per
damaged stretch the log-time range and, where the message indexes survived, the messages lost
per topic. A file ``metadata.yaml`` lists but the folder lacks is reported, never dropped
silently. Then ``metadata.yaml`` is rewritten from every file, with what the repair lost in its
``custom_data``, so that every reader (rosbags, mcap, rosbag2 in time order) opens the bag and
the bag says what it lacks.
"""

import json
import os
import shutil
from pathlib import Path

from ruamel.yaml import YAML

from .bag import (
    BagError,
    closed_parts,
    finish_part,
    open_parts,
    read_custom_data,
    write_metadata,
)
from .mcap_file import McapPart
from .verify import scan_file


def rewrite(scan, folder):
    """Write the sound messages of ``scan`` as a new file ``folder/folder.mcap``.

    ``folder`` (``NAME_N``, must not exist) is then ready for ``finish_part``. Returns
    (messages kept, messages dropped because their channel or schema is unknown).
    """
    folder.mkdir()
    part = McapPart(folder / (folder.name + '.mcap'), library='dsbeam bag repair')
    channels, dropped = {}, 0
    try:
        for cid, channel in sorted(scan.channels.items()):
            schema = scan.schemas.get(channel.schema_id)
            if schema is None:
                continue
            channels[cid] = part.add_channel(
                channel.topic, schema.name, text=schema.data.decode('utf-8', 'replace'),
                qos_yaml=channel.metadata.get('offered_qos_profiles', ''))
        for cid, stamp, data in sorted(scan.messages, key=lambda m: m[1]):
            if cid in channels:
                part.write(channels[cid], stamp, data)
            else:
                dropped += 1
        part.close()
    except BaseException:
        part.abandon()
        raise
    return part.message_count, dropped


def _listed(path):
    """The file names ``metadata.yaml`` lists (empty when it has none or cannot be read)."""
    try:
        with open(path / 'metadata.yaml', encoding='utf-8') as f:
            meta = YAML(typ='safe').load(f)['rosbag2_bagfile_information']
        return [str(name) for name in meta.get('relative_file_paths') or []]
    except Exception:  # noqa: BLE001 - missing, or YAML ruamel cannot read: nothing listed
        return []


def repair(path):
    """Repair the bag folder ``path``; return a report dict (what was recovered, the totals)."""
    path = Path(path)
    if not path.is_dir():
        raise BagError('%s is not a bag folder' % path)
    report = {'recovered_files': [], 'recovered_messages': 0, 'damaged_files': [],
              'missing_files': []}
    files = {p.resolve(): p for _, p in (*closed_parts(path), *open_parts(path))}
    for name in _listed(path):
        listed = path / name
        if not listed.is_file():
            report['missing_files'].append(name)
        else:
            files.setdefault(listed.resolve(), listed)
    for file in sorted(files.values(), key=lambda p: p.name):
        _repair_file(path, file, report)
    custom = read_custom_data(path)
    custom.pop('recorded_by', None)
    lost = [f for f in report['recovered_files'] if f['damage'] or f['dropped']]
    if lost or report['missing_files'] or report['damaged_files']:
        custom['dsbeam.complete'] = 'false'
        custom['dsbeam.repaired'] = json.dumps(
            {'lost': {f['file']: f['damage'] for f in lost},
             'missing_files': report['missing_files'],
             'unreadable_files': report['damaged_files']}, sort_keys=True)
    try:
        info = write_metadata(path, custom)
    except BagError as exc:
        raise BagError('%s: metadata.yaml not rewritten: %s' % (path, exc)) from None
    report.update(files=info['relative_file_paths'], message_count=info['message_count'],
                  duration=info['duration']['nanoseconds'] * 1e-9)
    return report


def _repair_file(bag, file, report):
    """Check ``file``; rewrite it into ``bag`` from what reads whole unless it is sound."""
    try:
        scan = scan_file(file)
    except OSError as exc:
        report['damaged_files'].append({'file': file.name, 'reason': str(exc)})
        return
    if scan.sound and file.parent == bag:
        return
    name = file.stem
    scratch = bag / ('.repair_' + name)
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir()
    kept, dropped = rewrite(scan, scratch / name)
    # The original goes only once its records are safe in the new file.
    if file.parent != bag:
        shutil.rmtree(file.parent)
    else:
        file.unlink()
    os.replace(scratch / name, bag / name)
    shutil.rmtree(scratch)
    finished = finish_part(bag / name)
    if kept == 0:
        finished.unlink()
    entry = {'file': finished.name, 'messages': kept, 'truncated': not scan.ended_cleanly,
             'dropped': dropped, 'damage': scan.lost_by_topic()}
    if scan.summary_problem and scan.ended_cleanly:
        entry['summary_rebuilt'] = scan.summary_problem     # no message lost by that alone
    report['recovered_files'].append(entry)
    report['recovered_messages'] += kept
