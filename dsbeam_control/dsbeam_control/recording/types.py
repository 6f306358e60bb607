"""Message definitions and type hashes for bags: ROS 2 Jazzy's types plus the stack's own.

A rosbag2 MCAP file carries, per topic, the message definition (``ros2msg`` text with its
dependencies) and the RIHS01 type hash. ``rosbags`` knows Jazzy's standard messages; the
``dsbeam_msgs`` definitions are registered from their installed ``.msg`` files. rosbags computes
the hash as rosidl does (tested against rosidl's type descriptions and the live graph).
"""

import functools
import glob
import os

from rosbags.typesys import Stores, get_types_from_msg, get_typestore


class UnknownTypeError(ValueError):
    """A message type this stack cannot describe in a bag."""


def _dsbeam_msgs_share():
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory('dsbeam_msgs')
    except (ImportError, LookupError):
        return None


@functools.lru_cache(maxsize=1)
def typestore():
    """The rosbags typestore of Jazzy with the ``dsbeam_msgs`` messages registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    share = _dsbeam_msgs_share()
    if share is not None:
        types = {}
        for path in sorted(glob.glob(os.path.join(share, 'msg', '*.msg'))):
            name = 'dsbeam_msgs/msg/' + os.path.splitext(os.path.basename(path))[0]
            with open(path, encoding='utf-8') as f:
                types.update(get_types_from_msg(f.read(), name))
        store.register(types)
    return store


def definition(msgtype):
    """(message definition text, RIHS01 hash) of ``msgtype`` (``pkg/msg/Name``).

    Raises ``UnknownTypeError`` for a type neither Jazzy's standard set nor ``dsbeam_msgs``
    defines (a bag needs its definition to be readable).
    """
    store = typestore()
    if msgtype not in store.fielddefs:
        raise UnknownTypeError('no message definition for %r (known: the ROS 2 Jazzy standard '
                               'messages and dsbeam_msgs)' % (msgtype,))
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)
