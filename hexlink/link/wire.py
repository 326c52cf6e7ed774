"""The MAVLink 2 wire format done with ``struct``: the fast path under :mod:`hexlink.link.codec`.

pymavlink's generated parser walks a frame through several layers of Python per message
(``parse_char`` → ``__parse_char_legacy`` → ``decode``) and its ``pack`` builds a header object,
a bytearray and a CRC object per frame. At one feedback pair and one command per control tick
that was about a third of an in-process flight. This module packs and unpacks a whole frame
with one ``struct`` call for the payload and one C CRC call (pymavlink's own ``fastcrc``
``mcrf4xx``), from the layout pymavlink generated for each message class — so the field order,
types, CRC_EXTRA and MAVLink 2 payload truncation are pymavlink's, not re-typed here.

Scope, deliberately narrow so that the result is the same as pymavlink's by construction:

- only MAVLink 2 frames whose incompat flags are 0 or "signed" (the signature is carried,
  not checked — as pymavlink does without a key; :mod:`hexlink.link.signing` checks it);
- only message classes without char/string fields (their null-termination rules stay
  pymavlink's);
- :func:`unpack_frame` returns ``None`` for anything it does not fully accept (unknown id,
  truncated, bad CRC, other flags): the caller then hands the bytes to pymavlink, so every
  rejection and every counter stays exactly what it was.

Decoded messages are instances of pymavlink's own classes with the same header, CRC and raw
frame (``get_msgbuf()``) as pymavlink's decoder gives; ``tests/test_wire.py`` checks both
directions against pymavlink for every eligible message of the dialect.
"""

from __future__ import annotations

import operator
import os
import struct
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

_MAGIC_V2 = 0xFD
_IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, msgid low 16, msgid high 8
_HEADER_LEN = _HEADER.size  # 10
_CRC = struct.Struct("<H")

#: pymavlink's C CRC (CRC-16/MCRF4XX), or None when fastcrc is missing — then the fast path is off.
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)


@dataclass(frozen=True)
class Layout:
    """How one message class lies on the wire (all of it read from pymavlink's generated class)."""

    cls: type
    msg_id: int
    crc_extra: int
    payload: struct.Struct
    #: per wire field, in wire order: (attribute name, array length or 0)
    wire_fields: tuple[tuple[str, int], ...]
    #: per constructor argument, in declaration order: (start index in the unpacked tuple, array length or 0)
    ctor_slices: tuple[tuple[int, int], ...]
    #: the wire fields' values of a message, in wire order (arrays as they are)
    getter: operator.attrgetter
    has_arrays: bool
    crc_extra_byte: bytes
    #: the attributes pymavlink's constructor gives every instance besides the fields
    #: (``_type``, ``_fieldnames``, …); a decoded message starts as a copy of these
    template: dict
    fieldnames: tuple[str, ...]
    #: per wire field, the index of its constructor argument
    ctor_of_wire: tuple[int, ...]
    #: without arrays: the unpacked tuple → the constructor's arguments, in order
    arrange: operator.itemgetter | None


def _layout(cls: type) -> Layout | None:
    """The layout of ``cls``, or None if it has char fields (left to pymavlink)."""
    if "char" in cls.fieldtypes or "s" in cls.unpacker.format or "c" in cls.unpacker.format:
        return None
    wire = cls.ordered_fieldnames
    arrays = cls.array_lengths  # per wire field
    lengths = cls.lengths  # per wire field: elements on the wire
    starts = [sum(lengths[:j]) for j in range(len(wire))]
    ctor = tuple((starts[j], arrays[j]) for j in cls.orders)  # orders: declaration index → wire index
    by_name = dict(zip(wire, arrays))
    blank = cls(*[[0] * by_name[f] if by_name[f] else 0 for f in cls.fieldnames])
    template = {k: v for k, v in vars(blank).items() if k not in cls.fieldnames}
    return Layout(
        cls,
        cls.id,
        cls.crc_extra,
        cls.unpacker,
        tuple(zip(wire, arrays)),
        ctor,
        operator.attrgetter(*wire) if len(wire) > 1 else (lambda m, _n=wire[0]: (getattr(m, _n),)),
        any(arrays),
        bytes((cls.crc_extra,)),
        template,
        tuple(cls.fieldnames),
        tuple(cls.orders.index(j) for j in range(len(wire))),
        None if any(arrays) else _getter(*(start for start, _ in ctor)),
    )


def _getter(*indices: int):
    """itemgetter that always returns a tuple (itemgetter(i) alone returns the item)."""
    if len(indices) == 1:
        return lambda t, _i=indices[0]: (t[_i],)
    return operator.itemgetter(*indices)


def _layouts() -> dict[int, Layout]:
    if _mcrf4xx is None:
        return {}
    out = {}
    for msg_id, cls in mavlink2.mavlink_map.items():
        lay = _layout(cls)
        if lay is not None:
            out[msg_id] = lay
    return out


#: message id → layout, for every eligible message of the dialect
LAYOUTS: dict[int, Layout] = _layouts()
_BY_CLASS: dict[type, Layout] = {lay.cls: lay for lay in LAYOUTS.values()}


def layout_of(msg: mavlink2.MAVLink_message) -> Layout | None:
    """The fast layout for ``msg``'s class, or None (pack it with pymavlink)."""
    return _BY_CLASS.get(type(msg))


def _frame(lay: Layout, values, seq: int, system_id: int, component_id: int) -> tuple[bytes, bytes, int]:
    """(frame, truncated payload, CRC) of one unsigned MAVLink 2 frame; ``values`` the wire
    fields in wire order, arrays as sequences."""
    if lay.has_arrays:
        flat: list = []
        for v, (_, count) in zip(values, lay.wire_fields):
            if count:
                flat.extend(v)
            else:
                flat.append(v)
        values = flat
    # MAVLink 2 drops trailing zero bytes of the payload, keeping at least one
    payload = lay.payload.pack(*values).rstrip(b"\0") or b"\0"
    mid = lay.msg_id
    body = _HEADER.pack(_MAGIC_V2, len(payload), 0, 0, seq, system_id, component_id, mid & 0xFFFF, mid >> 16) + payload
    crc = _mcrf4xx(body[1:] + lay.crc_extra_byte, 0xFFFF)
    return body + _CRC.pack(crc), payload, crc


def pack_frame(lay: Layout, msg: mavlink2.MAVLink_message, seq: int, system_id: int, component_id: int) -> bytes:
    """One unsigned MAVLink 2 frame of ``msg``, byte for byte what pymavlink's ``pack`` gives.

    Like pymavlink it also leaves the frame on the message (``get_msgbuf()``, header, CRC),
    which the tlog writer reads. Raises ``struct.error`` for a value that does not fit its
    field, as pymavlink does.
    """
    frame, payload, crc = _frame(lay, lay.getter(msg), seq, system_id, component_id)
    msg._header = mavlink2.MAVLink_header(lay.msg_id, 0, 0, len(payload), seq, system_id, component_id)
    msg._payload = payload
    msg._crc = crc
    msg._msgbuf = bytearray(frame)
    return frame


def pack_args(lay: Layout, args: tuple, seq: int, system_id: int, component_id: int) -> bytes:
    """The frame of ``lay.cls(*args)`` without building the message object (the hot senders:
    the daemon's motor command, the simulator's feedback). ``args`` in the constructor's order."""
    return _frame(lay, [args[i] for i in lay.ctor_of_wire], seq, system_id, component_id)[0]


def layout_of_class(cls: type) -> Layout | None:
    """The fast layout for message class ``cls``, or None."""
    return _BY_CLASS.get(cls)


def unpack_frame(data: bytes, start: int) -> tuple[mavlink2.MAVLink_message, int] | None:
    """The message whose frame begins at ``data[start]`` and the index just after it — or None
    when this fast path does not fully accept the frame there (the caller then asks pymavlink,
    which decides and counts exactly as before)."""
    n = len(data)
    if n - start < _HEADER_LEN + 2:
        return None
    magic, mlen, flags, compat, seq, system_id, component_id, id_low, id_high = _HEADER.unpack_from(data, start)
    if magic != _MAGIC_V2 or flags & ~_IFLAG_SIGNED:
        return None
    lay = LAYOUTS.get(id_low | (id_high << 16))
    if lay is None:
        return None
    sig = _SIGNATURE_LEN if flags else 0
    crc_at = start + _HEADER_LEN + mlen
    end = crc_at + 2 + sig
    if end > n:
        return None
    (crc,) = _CRC.unpack_from(data, crc_at)
    if _mcrf4xx(data[start + 1 : crc_at] + lay.crc_extra_byte, 0xFFFF) != crc:
        return None
    size = lay.payload.size
    if mlen > size:  # longer than its message: a fake header whose CRC matched by chance (codec.payload_fits)
        return None
    if mlen < size:  # MAVLink 2 truncation: the dropped bytes were zeros
        t = lay.payload.unpack(data[start + _HEADER_LEN : crc_at] + bytes(size - mlen))
    else:
        t = lay.payload.unpack_from(data, start + _HEADER_LEN)
    # the instance pymavlink's decoder builds (its constructor only stores the arguments),
    # built here from the class's template without running that constructor
    frame = bytearray(data[start:end])
    attrs = lay.template.copy()
    if lay.has_arrays:
        attrs.update(
            zip(lay.fieldnames, [t[i] if not count else list(t[i : i + count]) for i, count in lay.ctor_slices])
        )
    else:
        attrs.update(zip(lay.fieldnames, lay.arrange(t)))
    attrs["_msgbuf"] = frame
    attrs["_payload"] = frame[6 : -(2 + sig)]  # pymavlink's own (MAVLink 1) slice, kept for identity
    attrs["_crc"] = crc
    attrs["_header"] = mavlink2.MAVLink_header(lay.msg_id, flags, compat, mlen, seq, system_id, component_id)
    m = object.__new__(lay.cls)
    m.__dict__ = attrs
    return m, end
