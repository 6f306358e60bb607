"""Shared output of the benchmark scripts: result files and the README section they quote."""

import csv
import os

# realpath: the package may be imported through the colcon build tree's symlinks.
REPO_README = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.realpath(__file__)))), 'README.md')


def write_results(directory, stem, text, rows):
    """Write ``<stem>.md`` (the text) and ``<stem>.csv`` (the rows, dicts) into ``directory``."""
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, stem + '.md'), 'w') as stream:
        stream.write(text)
    with open(os.path.join(directory, stem + '.csv'), 'w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def update_readme_section(name, text, readme=REPO_README):
    """Replace the README text between ``<!-- name:start -->`` and ``<!-- name:end -->``.

    README.md thus quotes exactly the last full run of the benchmark.
    """
    start_marker, end_marker = '<!-- %s:start -->' % name, '<!-- %s:end -->' % name
    with open(readme) as stream:
        content = stream.read()
    start, end = content.index(start_marker), content.index(end_marker)
    with open(readme, 'w') as stream:
        stream.write(content[:start] + start_marker + '\n' + text + content[end:])
