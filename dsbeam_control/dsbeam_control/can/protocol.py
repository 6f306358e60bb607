"""CANopen (CiA 301) frames used by the driver: COB-IDs, NMT, SYNC, expedited SDO, EMCY, heartbeat.

Only what the rack drives need: expedited SDO transfers (objects of at most 4 bytes), the
predefined connection set of COB-IDs, and the NMT commands. Every decoder checks the frame's
length and raises :class:`FrameError` for a malformed one, so the caller can count and ignore it.
"""

import struct

# Function codes of the predefined connection set (CiA 301, 11-bit identifiers).
NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580   # server (drive) to client (master)
SDO_RX_BASE = 0x600   # client to server
HEARTBEAT_BASE = 0x700

COB_FUNCTION_MASK, COB_NODE_MASK, COB_ID_MASK = 0x780, 0x07F, 0x7FF   # of an 11-bit identifier

# SocketCAN error-frame classes (linux/can/error.h), carried in the identifier of error frames.
CAN_ERR_TX_TIMEOUT, CAN_ERR_CRTL, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x1, 0x4, 0x40, 0x100

# Communication objects (CiA 301) the driver reads, writes or maps: (index, subindex, size
# [bytes], signed); the PDO parameter records are per PDO number n (0 to 3): base + n.
DEVICE_TYPE = (0x1000, 0, 4, False)
ERROR_REGISTER = (0x1001, 0, 1, False)
SYNC_COB_ID = (0x1005, 0, 4, False)
COMMUNICATION_CYCLE_PERIOD = (0x1006, 0, 4, False)       # [us]: the SYNC period
EMCY_COB_ID = (0x1014, 0, 4, False)
CONSUMER_HEARTBEAT_TIME = (0x1016, 1, 4, False)          # node id << 16 | time [ms]
PRODUCER_HEARTBEAT_TIME = (0x1017, 0, 2, False)          # [ms]
IDENTITY = 0x1018                                        # record: vendor, product, rev, serial
VENDOR_ID, PRODUCT_CODE = (0x1018, 1, 4, False), (0x1018, 2, 4, False)
REVISION_NUMBER, SERIAL_NUMBER = (0x1018, 3, 4, False), (0x1018, 4, 4, False)
ERROR_BEHAVIOUR = 0x1029           # sub 1: on a communication error 0 pre-op, 1 none, 2 stopped
RPDO_COMMUNICATION, RPDO_MAPPING = 0x1400, 0x1600        # + n
TPDO_COMMUNICATION, TPDO_MAPPING = 0x1800, 0x1A00        # + n
PDO_PARAMETERS_END = 0x1C00                              # the PDO area is 0x1400 to 0x1BFF
PDO_COB_ID, PDO_TRANSMISSION_TYPE, PDO_EVENT_TIMER = 1, 2, 5   # subindices of a record
PDO_RECORDS = 4                      # PDOs per direction of the predefined connection set
COB_ID_INVALID = 0x80000000          # bit 31 of a PDO's COB-ID: the PDO does not exist
COB_ID_NO_RTR = 0x40000000           # bit 30: no remote request allowed
EVENT_DRIVEN_PROFILE = 255           # PDO transmission type: event-driven (device profile)
EVENT_DRIVEN_TYPES = (254, 255)      # an RPDO of these acts on reception, not at the SYNC
DEVICE_PROFILE_MASK, CIA402_PROFILE = 0xFFFF, 402        # the device type's low 16 bits

# NMT commands and the node states a heartbeat reports.
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82
BOOT_UP, STOPPED, OPERATIONAL, PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
NMT_STATE_NAMES = {BOOT_UP: 'boot-up', STOPPED: 'stopped', OPERATIONAL: 'operational',
                   PRE_OPERATIONAL: 'pre-operational'}

# SDO command specifiers (expedited transfers only): the client (ccs) or server (scs) command
# in bits 5..7, then n (bytes that hold no data, bits 2..3), e (expedited, bit 1) and s (size
# indicated, bit 0). CiA 301 allows an expedited transfer without a size (e = 1, s = 0): the
# data then fill the object's size.
_SDO_DOWNLOAD = {1: 0x2F, 2: 0x2B, 4: 0x23}   # initiate download, expedited, size indicated
_CCS_DOWNLOAD, _CCS_UPLOAD, _SCS_UPLOAD, _CS_ABORT = 1, 2, 2, 4
_SDO_DOWNLOAD_OK = 0x60
_SDO_UPLOAD_REQUEST = 0x40
_SDO_ABORT = 0x80
_EXPEDITED, _SIZE_INDICATED = 0x02, 0x01

# Common SDO abort codes (CiA 301 table 22) for the emulated server and for readable errors.
ABORT_NO_OBJECT = 0x06020000
ABORT_NO_SUBINDEX = 0x06090011
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_READ_ONLY = 0x06010002
ABORT_WRITE_ONLY = 0x06010001
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_MAPPING_LENGTH = 0x06040042
ABORT_LENGTH = 0x06070010
ABORT_RANGE = 0x06090030
ABORT_VALUE_HIGH = 0x06090031
ABORT_COMMAND = 0x05040001
ABORT_STATE = 0x08000022
ABORT_NAMES = {ABORT_NO_OBJECT: 'object does not exist', ABORT_READ_ONLY: 'object is read-only',
               ABORT_NO_SUBINDEX: 'sub-index does not exist',
               ABORT_UNSUPPORTED_ACCESS: 'unsupported access to an object',
               ABORT_WRITE_ONLY: 'object is write-only', ABORT_LENGTH: 'data length mismatch',
               ABORT_NOT_MAPPABLE: 'object cannot be mapped to the PDO',
               ABORT_MAPPING_LENGTH: 'mapped objects exceed the PDO length',
               ABORT_RANGE: 'value out of range', ABORT_VALUE_HIGH: 'value too high',
               ABORT_COMMAND: 'unknown command specifier',
               ABORT_STATE: 'not allowed in the present device state'}
MISSING_OBJECT_ABORTS = (ABORT_NO_OBJECT, ABORT_NO_SUBINDEX)


class FrameError(ValueError):
    """A frame that does not decode (wrong length or content); the message says why."""


class SdoAbortError(Exception):
    """The drive refused an SDO transfer; carries the abort code."""

    def __init__(self, node_id, index, subindex, code):
        self.node_id, self.index, self.subindex, self.code = node_id, index, subindex, code
        super().__init__('drive %d refused SDO 0x%04X:%d: 0x%08X (%s)' % (
            node_id, index, subindex, code, ABORT_NAMES.get(code, 'abort')))


def check_node_id(node_id):
    """Return ``node_id`` if it is a valid CANopen node id (1..127), else raise ValueError."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
        raise ValueError('CANopen node ids are integers in 1..127, got %r' % (node_id,))
    return node_id


def nmt(command, node_id=0):
    """(arbitration id, data) of an NMT command to one node (0: all nodes)."""
    return NMT_ID, bytes((command, node_id))


def sdo_download(index, subindex, value, size, signed=False):
    """Data (8 bytes) of an expedited SDO download request writing ``value`` of ``size`` bytes."""
    if size not in _SDO_DOWNLOAD:
        raise ValueError('expedited SDO writes 1, 2 or 4 bytes, got %r' % (size,))
    payload = int(value).to_bytes(size, 'little', signed=signed).ljust(4, b'\0')
    return struct.pack('<BHB', _SDO_DOWNLOAD[size], index, subindex) + payload


def sdo_upload_request(index, subindex):
    """Data (8 bytes) of an SDO upload (read) request."""
    return struct.pack('<BHB4x', _SDO_UPLOAD_REQUEST, index, subindex)


def sdo_abort(index, subindex, code):
    """Data (8 bytes) of an SDO abort."""
    return struct.pack('<BHBI', _SDO_ABORT, index, subindex, code)


def decode_sdo_response(data):
    """Decode a server's SDO response.

    Returns ('download', index, sub, None), ('upload', index, sub, raw bytes) or
    ('abort', index, sub, code).
    """
    if len(data) != 8:
        raise FrameError('SDO response has %d bytes, expected 8' % len(data))
    command, index, subindex = struct.unpack_from('<BHB', data)
    if command == _SDO_DOWNLOAD_OK:
        return 'download', index, subindex, None
    if command >> 5 == _SCS_UPLOAD and command & _EXPEDITED:
        # Without a size indication the four data bytes are returned; the caller keeps the
        # object's size of them (CiA 301 7.2.4.3.3).
        size = 4 - (command >> 2 & 3) if command & _SIZE_INDICATED else 4
        return 'upload', index, subindex, bytes(data[4:4 + size])
    if command == _SDO_ABORT:
        return 'abort', index, subindex, struct.unpack_from('<I', data, 4)[0]
    if command >> 5 == _SCS_UPLOAD:
        raise FrameError('SDO upload of 0x%04X:%d answered as a segmented transfer: the driver '
                         'reads objects of at most 4 bytes, expedited' % (index, subindex))
    raise FrameError('SDO response command 0x%02X is not an expedited response' % command)


def decode_sdo_request(data):
    """Decode a client's SDO request.

    Returns (kind, index, sub, payload, sized): ('download', index, sub, raw bytes, sized)
    where ``sized`` says whether the client indicated the size (without, the raw bytes are
    all four and fill the object's size), ('upload', index, sub, None, True) or ('abort',
    index, sub, code, True): a client's abort, which needs no answer.
    """
    if len(data) != 8:
        raise FrameError('SDO request has %d bytes, expected 8' % len(data))
    command, index, subindex = struct.unpack_from('<BHB', data)
    if command >> 5 == _CCS_DOWNLOAD and command & _EXPEDITED:
        if not command & _SIZE_INDICATED:
            return 'download', index, subindex, bytes(data[4:8]), False
        return 'download', index, subindex, bytes(data[4:8 - (command >> 2 & 3)]), True
    if command == _SDO_UPLOAD_REQUEST:
        return 'upload', index, subindex, None, True
    if command >> 5 == _CS_ABORT:
        return 'abort', index, subindex, struct.unpack_from('<I', data, 4)[0], True
    raise FrameError('SDO request command 0x%02X is not supported (expedited only)' % command)


def sdo_upload_response(index, subindex, raw):
    """Data (8 bytes) of an expedited upload response carrying ``raw`` (1..4 bytes)."""
    code = {1: 0x4F, 2: 0x4B, 3: 0x47, 4: 0x43}[len(raw)]
    return struct.pack('<BHB', code, index, subindex) + bytes(raw).ljust(4, b'\0')


def sdo_download_response(index, subindex):
    """Data (8 bytes) of a download confirmation."""
    return struct.pack('<BHB4x', _SDO_DOWNLOAD_OK, index, subindex)


def emcy(error_code, error_register, vendor=b''):
    """Data (8 bytes) of an EMCY frame."""
    return struct.pack('<HB', error_code, error_register) + bytes(vendor[:5]).ljust(5, b'\0')


def decode_emcy(data):
    """(error code, error register) of an EMCY frame; code 0 means 'error reset / no error'."""
    if len(data) != 8:
        raise FrameError('EMCY frame has %d bytes, expected 8' % len(data))
    return struct.unpack_from('<HB', data)


def decode_heartbeat(data):
    """The NMT state reported by a heartbeat (or boot-up) frame."""
    if len(data) != 1:
        raise FrameError('heartbeat frame has %d bytes, expected 1' % len(data))
    state = data[0] & 0x7F
    if state not in NMT_STATE_NAMES:
        raise FrameError('heartbeat reports unknown NMT state 0x%02X' % state)
    return state


# EMCY error codes (CiA 301 / CiA 402): the ones the stack itself sends, and the names the
# driver gives in its messages.
EMCY_ERROR_RESET = 0x0000
EMCY_HEARTBEAT = 0x8130             # life guard or heartbeat error (a lost master)
ERROR_REGISTER_COMMUNICATION = 0x11  # 0x1001 bits: generic error and communication
EMCY_OVER_CURRENT = 0x2310          # the emulated drives' default injected fault
EMCY_PDO_LENGTH = 0x8210            # PDO not processed due to length error
ERROR_REGISTER_CURRENT = 0x03       # 0x1001 bits: generic error and current
EMCY_NAMES = {EMCY_ERROR_RESET: 'error reset', 0x1000: 'generic error',
              EMCY_OVER_CURRENT: 'continuous over-current',
              0x3210: 'DC link over-voltage', 0x4210: 'excess temperature (device)',
              0x5530: 'EEPROM fault', 0x7121: 'motor blocked', 0x7305: 'incremental encoder 1',
              0x8130: 'life guard or heartbeat error', 0x8140: 'recovered from bus-off',
              0x8611: 'following error', EMCY_PDO_LENGTH: 'PDO length error',
              0xFF00: 'manufacturer specific'}


def emcy_name(code):
    """A readable name of an EMCY error code (by its class when not listed)."""
    if code in EMCY_NAMES:
        return EMCY_NAMES[code]
    classes = {0x1: 'generic', 0x2: 'current', 0x3: 'voltage', 0x4: 'temperature',
               0x5: 'device hardware', 0x6: 'device software', 0x7: 'additional modules',
               0x8: 'monitoring / communication', 0x9: 'external error', 0xF: 'device specific'}
    return '%s error' % classes.get(code >> 12, 'unknown')
