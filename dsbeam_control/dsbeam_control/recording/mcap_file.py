"""One MCAP file of a rosbag2 bag, written with the official ``mcap`` writer.

What ``ros2 bag record -s mcap`` writes per file: profile ``ros2``, one schema per message type
(``ros2msg`` or ``ros2idl`` text), one channel per topic (``cdr``, its offered QoS profiles in
the channel metadata as rosbag2 stores them), zstd chunks of about 1 MiB, message indexes and
a summary. The official writer also stores a CRC of every chunk's records and of the summary,
so a reader can tell a damaged chunk from a sound one (``recording/verify.py``): the
rosbags writer stores none.
"""

import io

from mcap.writer import CompressionType, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from ruamel.yaml import YAML

from .types import definition

CHUNK_SIZE = 1 << 20          # [bytes] of records per chunk before it is compressed
IDL_MARK = '=' * 80 + '\nIDL: '


def qos_text(qos):
    """The offered QoS profiles (rosbags Qos) as rosbag2 writes them into channel metadata."""
    stream = io.StringIO()
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    yaml.dump(dump_qos_v9(list(qos)), stream)
    return stream.getvalue().strip()


class McapPart:
    """Write one ``.mcap`` file (it must not exist); raw CDR messages in, CRC'd chunks out.

    Every method may raise ``OSError`` from the file (disk full, file size limit); after one,
    :meth:`abandon` closes the file without its summary.
    """

    def __init__(self, path, library='dsbeam'):
        self.path = path
        self._file = open(path, 'xb')
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE,
                              compression=CompressionType.ZSTD, enable_crcs=True,
                              enable_data_crcs=True)
        self._writer.start(profile='ros2', library=library)
        self._schemas = {}
        self.message_count = 0

    def add_channel(self, topic, msgtype, qos=(), text=None, qos_yaml=None):
        """Register ``topic`` of ``msgtype``; return its channel id.

        ``text`` is the message definition (default: the one the stack knows for the type);
        ``qos_yaml`` the offered QoS profiles as already serialized (default: from ``qos``).
        """
        if msgtype not in self._schemas:
            if text is None:
                text = definition(msgtype)[0]
            encoding = 'ros2idl' if text.startswith(IDL_MARK) else 'ros2msg'
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding=encoding, data=text.encode('utf-8'))
        return self._writer.register_channel(
            topic=topic, message_encoding='cdr', schema_id=self._schemas[msgtype],
            metadata={'offered_qos_profiles': qos_text(qos) if qos_yaml is None else qos_yaml})

    def write(self, channel, stamp, data):
        """Append message ``data`` (CDR bytes) of ``channel`` logged at ``stamp`` [ns]."""
        self._writer.add_message(channel_id=channel, log_time=stamp, publish_time=stamp,
                                 data=bytes(data))
        self.message_count += 1

    def close(self):
        """Write the last chunk, the indexes and the summary; close the file."""
        self._writer.finish()
        self._file.close()

    def abandon(self):
        """Close the file as it is (after a failed write): what reached it stays."""
        try:
            self._file.close()      # flushes what fits; the descriptor is closed regardless
        except OSError:
            pass
