"""Shared parts of the benchmark scripts (result files, README sections, probes, goals).

Result files and the README section they quote; the loop probe processes; a goal loop; the CPU
time of a process.
"""

import csv
import glob
import json
import os
import signal
import subprocess
import sys

# realpath: the package may be imported through the colcon build tree's symlinks.
REPO_README = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.realpath(__file__)))), 'README.md')


def write_results(directory, stem, text, rows):
    """Write ``<stem>.md`` (the text) and ``<stem>.csv`` (the rows, dicts) into ``directory``.

    The CSV's columns are every key of the rows, in the order they first appear; a row without
    one leaves it empty.
    """
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, stem + '.md'), 'w') as stream:
        stream.write(text)
    with open(os.path.join(directory, stem + '.csv'), 'w', newline='') as stream:
        columns = list(dict.fromkeys(k for row in rows for k in row))
        writer = csv.DictWriter(stream, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def doc_pages(root=None):
    """README.md and every package's doc page (``<package>/doc/*.md``), absolute paths."""
    root = root or os.path.dirname(REPO_README)
    return [os.path.join(root, 'README.md'), os.path.join(root, 'tests', 'README.md'),
            *sorted(glob.glob(os.path.join(root, '*', 'doc', '*.md')))]


def update_readme_section(name, text, readme=None):
    """Replace the text between ``<!-- name:start -->`` and ``<!-- name:end -->``.

    In ``readme``, or (None) in whichever of :func:`doc_pages` holds the markers: the docs thus
    quote exactly the last full run of the benchmark.
    """
    start_marker, end_marker = '<!-- %s:start -->' % name, '<!-- %s:end -->' % name
    for page in [readme] if readme else doc_pages():
        if not os.path.exists(page):
            continue
        with open(page) as stream:
            content = stream.read()
        if start_marker in content:
            start, end = content.index(start_marker), content.index(end_marker)
            with open(page, 'w') as stream:
                stream.write(content[:start] + start_marker + '\n' + text + content[end:])
            return page
    raise ValueError('no page holds the markers of %r' % name)


LOOP_PROBE = os.path.join(os.path.dirname(REPO_README), 'dsbeam_control', 'benchmarks',
                          'loop_probe.py')


def start_probe(*argv):
    """Start benchmarks/loop_probe.py ARGV in its own session; its stdout is piped."""
    return subprocess.Popen([sys.executable, LOOP_PROBE, *argv], stdout=subprocess.PIPE,
                            text=True, start_new_session=True)


def probe_summary(proc, timeout):
    """The JSON line a probe prints at its end (it ends by itself; SIGINT after ``timeout``)."""
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=10.0)
    return json.loads(out.strip().splitlines()[-1])


GOALS = ([0.3, 0.0, 4.0, 0.0, 0.0], [0.15, -3.0, 0.0, 0.0, 20.0])   # configurations


def move_back_and_forth(client, move_type, done, goals=GOALS):
    """Send configuration goals in turn (each followed to its planned end) until ``done()``.

    ``client`` is a cli.ros_commands.RosClient, ``move_type`` dsbeam_msgs/srv/MoveTo. Returns
    how many goals were sent.
    """
    sent = 0
    while not done():
        x = goals[sent % len(goals)]
        request = move_type.Request()
        request.goal.type = 0
        request.goal.configuration.length = float(x[0])
        request.goal.configuration.a = [float(v) for v in x[1:3]]
        request.goal.configuration.b = [float(v) for v in x[3:5]]
        answer, _ = client.call(move_type, 'controller/move_to', request, 15.0)
        wait = answer.planned_duration + 0.2 if answer is not None and answer.success else 1.0
        client.spin_until(done, wait)
        sent += 1
    return sent


def process_cpu_seconds(pid):
    """User plus system CPU time of process ``pid`` so far [s] (from /proc)."""
    with open('/proc/%d/stat' % pid) as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
