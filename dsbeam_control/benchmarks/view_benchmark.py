#!/usr/bin/env python3
"""Live view: what the viewer costs, with no client and with one Foxglove client subscribed.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/view_benchmark.py [--seconds 30]``.
Brings up sim_node, the controller and ``viewer`` (``bringup --sim --view``'s processes), moves
the arm back and forth so that every state differs, and reads the viewer's CPU time from /proc
over ``--seconds`` without a client, then over ``--seconds`` with one WebSocket client
(subprotocol foxglove.sdk.v1) subscribed to every channel, counting what it receives. Writes
``results/view.md`` and the section ``view`` of ``dsbeam_control/doc/view.md``.
"""

import argparse
import json
import os
import struct
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
PORT = 8779


def cpu_seconds(pid):
    """User plus system CPU time of process ``pid`` so far [s] (from /proc)."""
    with open('/proc/%d/stat' % pid) as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def receive(url, seconds, counts):
    """Subscribe to every channel for ``seconds``; count messages and bytes per topic."""
    from websockets.sync.client import connect
    with connect(url, subprotocols=['foxglove.sdk.v1'], open_timeout=30) as ws:
        channels = {}
        while len(channels) < 2:
            message = ws.recv(timeout=30)
            if isinstance(message, str) and json.loads(message)['op'] == 'advertise':
                channels.update({c['id']: c['topic'] for c in json.loads(message)['channels']})
        ids = dict(enumerate(channels))
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': i, 'channelId': c} for i, c in ids.items()]}))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                message = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(message, bytes) and message[0] == 1:
                _, sub, _ = struct.unpack_from('<BIQ', message)
                topic = channels[ids[sub]]
                n, size = counts.get(topic, (0, 0))
                counts[topic] = (n + 1, size + len(message))


def main(argv=None):
    """Measure and write the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--out', default=RESULTS)
    args = parser.parse_args(argv)
    from dsbeam_control.benchmarking import update_readme_section, write_results
    from dsbeam_control.bringup import Stack
    from dsbeam_control.cli.ros_commands import RosClient

    from dsbeam_msgs.srv import Command, MoveTo
    stack = Stack(sim=True, quiet=True, view=PORT)
    viewer = stack.children[stack.names.index('viewer')]
    client = RosClient('view_benchmark')
    rows = []
    try:
        response, error = client.call(Command, 'drive/enable', Command.Request(), 30.0)
        if response is None or not response.success:
            raise SystemExit('enable failed: %s' % (error or response.message))
        moving = threading.Event()

        def back_and_forth():
            k = 0
            while not moving.is_set():
                request = MoveTo.Request()
                request.goal.type = 0
                request.goal.configuration.length = 0.2 + 0.03 * (k % 2)
                request.goal.configuration.a = [0.0, 4.0 * (k % 2)]
                request.goal.configuration.b = [0.0, 0.0]
                request.goal.speed_scaling = 0.5
                answer, _ = client.call(MoveTo, 'controller/move_to', request, 15.0)
                time.sleep(max(1.0, answer.planned_duration if answer else 1.0))
                k += 1
        mover = threading.Thread(target=back_and_forth, daemon=True)
        mover.start()
        time.sleep(3.0)
        for label, with_client in (('no client', False), ('one client', True)):
            counts = {}
            c0, t0 = cpu_seconds(viewer.pid), time.monotonic()
            if with_client:
                receive('ws://127.0.0.1:%d' % PORT, args.seconds, counts)
            else:
                time.sleep(args.seconds)
            wall = time.monotonic() - t0
            rows.append({'case': label, 'seconds': round(wall, 1),
                         'viewer_cpu_percent': round(100 * (cpu_seconds(viewer.pid) - c0) / wall,
                                                     1),
                         'scene_hz': round(counts.get('/arm_scene', (0, 0))[0] / wall, 1),
                         'markers_hz': round(counts.get('/sim_node/markers', (0, 0))[0] / wall,
                                             1),
                         'kib_per_s': round(sum(s for _, s in counts.values()) / wall / 1024, 1)})
        moving.set()
    finally:
        client.close()
        stack.stop()
    lines = ['| live view | viewer CPU [% of a core] | scenes [Hz] | markers [Hz] | sent [KiB/s] |',
             '| --- | --- | --- | --- | --- |']
    lines += ['| %s | %.1f | %.1f | %.1f | %.1f |' % (r['case'], r['viewer_cpu_percent'],
                                                      r['scene_hz'], r['markers_hz'],
                                                      r['kib_per_s']) for r in rows]
    text = '\n'.join(lines) + '\n'
    print(text)
    write_results(args.out, 'view', text, rows)
    if os.path.abspath(args.out) == RESULTS:
        update_readme_section('view', text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
