"""Deterministic filling of ROS 2 interface instances, for interface round-trip tests."""

import importlib
import re

_SEQ = re.compile(r'^sequence<(?P<inner>[^,>]+)(?:, (?P<bound>\d+))?>$')
_ARR = re.compile(r'^(?P<inner>[^\[]+)\[(?P<size>\d+)\]$')
_INT_RANGES = {
    'octet': 255, 'uint8': 255, 'int8': 127, 'char': 127, 'uint16': 65535, 'int16': 32767,
    'uint32': 2**32 - 1, 'int32': 2**31 - 1, 'uint64': 2**63, 'int64': 2**62,
}


def _interface_class(name):
    pkg, _, typ = name.partition('/')
    return getattr(importlib.import_module(pkg + '.msg'), typ)


def _scalar(kind, seed):
    if kind in ('double', 'float'):
        return float(seed) * 0.25 + 0.125
    if kind == 'boolean':
        return seed % 2 == 1
    if kind.startswith('string') or kind.startswith('wstring'):
        return 's%d' % seed
    if kind in _INT_RANGES:
        return seed % (_INT_RANGES[kind] + 1)
    if kind == 'byte':
        return bytes([seed % 256])
    if '/' in kind:
        return fill(_interface_class(kind)(), seed)
    raise TypeError('unsupported field type %r' % kind)


def fill(msg, seed=1):
    """Set every field of ``msg`` (recursively) to values derived from ``seed``; return it."""
    for i, (field, kind) in enumerate(msg.get_fields_and_field_types().items()):
        value_seed = seed * 31 + i
        seq = _SEQ.match(kind)
        arr = _ARR.match(kind)
        if seq:
            count = 2 if seq.group('bound') is None else min(2, int(seq.group('bound')))
            value = [_scalar(seq.group('inner'), value_seed + k) for k in range(count)]
        elif arr:
            size = int(arr.group('size'))
            value = [_scalar(arr.group('inner'), value_seed + k) for k in range(size)]
        else:
            value = _scalar(kind, value_seed)
        setattr(msg, field, value)
    return msg
