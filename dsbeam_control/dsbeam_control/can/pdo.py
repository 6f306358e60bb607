"""The PDO mapping the driver configures on every drive, and its packing.

One RPDO and two TPDOs per drive:

- RPDO1 (0x200 + id), synchronous: controlword (16 bit), target position (32 bit): 6 bytes,
  taking effect at the next SYNC;
- TPDO1 (0x180 + id), synchronous (after every SYNC): position actual, velocity actual (32 bit
  each): 8 bytes;
- TPDO2 (0x280 + id), on change (transmission type 255) and at least every 100 ms (event timer):
  statusword (16 bit): 2 bytes.

Why the statusword is not in the cyclic TPDO: with it, each drive needs a second cyclic frame
and the 250 Hz default rate would need 51 % of a 1 Mbit/s bus with worst-case stuffing, above
the 50 % ceiling; on change it costs a frame only when the drive state changes.
"""

import struct

from .cia402 import CONTROLWORD, POSITION_ACTUAL, STATUSWORD, TARGET_POSITION, VELOCITY_ACTUAL
from .protocol import COB_ID_INVALID  # noqa: F401 (the PDO code's name for it)

RPDOS = ((CONTROLWORD, TARGET_POSITION),)
TPDOS = ((POSITION_ACTUAL, VELOCITY_ACTUAL), (STATUSWORD,))
SYNCHRONOUS = 1          # transmission type: every SYNC
ON_CHANGE = 255          # transmission type: event-driven (device profile specific)
TPDO_TRANSMISSION = (SYNCHRONOUS, ON_CHANGE)
TPDO_EVENT_TIMER = (0, 100)   # [ms]: the on-change statusword is also sent every 100 ms

_FORMAT = {(1, False): 'B', (1, True): 'b', (2, False): 'H', (2, True): 'h', (4, False): 'I',
           (4, True): 'i'}


def mapping_entry(obj):
    """The 32-bit mapping entry (index, subindex, bit length) of an object."""
    index, subindex, size, _ = obj
    return index << 16 | subindex << 8 | size * 8


def unpack_mapping_entry(value):
    """(index, subindex, size in bytes) of a mapping entry."""
    return value >> 16, (value >> 8) & 0xFF, (value & 0xFF) // 8


def pdo_struct(objects):
    """A struct.Struct packing the objects of one PDO in order (little endian)."""
    return struct.Struct('<' + ''.join(_FORMAT[obj[2], obj[3]] for obj in objects))


def pdo_bytes(objects):
    """Data bytes of one PDO."""
    return sum(obj[2] for obj in objects)


RPDO_BYTES = tuple(pdo_bytes(p) for p in RPDOS)
TPDO_BYTES = tuple(pdo_bytes(p) for p in TPDOS)
CYCLIC_TPDO_BYTES = tuple(n for n, t in zip(TPDO_BYTES, TPDO_TRANSMISSION, strict=True)
                          if t == SYNCHRONOUS)
