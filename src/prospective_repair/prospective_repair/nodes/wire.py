"""The lock-step messages serialized by hand, and the compiled lanes' direct calls.

Publishing pre-serialized bytes and taking raw bytes skips rclpy's conversion between Python
message objects and C structs, about half the CPU of a round trip here. On the wire they are
the same standard messages (any tool reads them); every message is checked against rclpy's
own serializer when a codec is built, and anything this reader does not follow is handed to
``messages.multiarray_values`` (rclpy's deserializer at worst).
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence
import struct
from typing import Any, TYPE_CHECKING

from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, Int32MultiArray

from .messages import (action_from_values, ActionRequest, ACTION_FIELDS, labelled_layout,
                       MAX_INDICATORS, multiarray_values, Observation, observation_fields,
                       observation_from_values)

if TYPE_CHECKING:
    from numba.core.dispatcher import Dispatcher

class WireFormat:
    """A ``Float64MultiArray`` or ``Int32MultiArray`` with a fixed labelled layout: the CDR
    bytes up to the data, computed once by rclpy, then the packed values. ``decode`` reads a
    message of exactly this layout with two comparisons and one unpack.

    CDR pads the label string to 4 bytes and a ``Float64MultiArray``'s data to 8, and leaves the
    padding's content open (rclpy's serializer leaves whatever was in memory there). So
    ``prefix``, what ``encode`` sends, has zeroed padding, and ``decode`` compares the bytes
    around the padding only: ``head`` (up to the label's end) and ``dims`` (size, stride,
    data_offset and the data's length, at ``dims_at``)."""

    def __init__(self, msg_type: type, fields: tuple[str, ...]) -> None:
        self.msg_type = msg_type
        self.typecode = 'd' if msg_type is Float64MultiArray else 'i'
        n = len(fields)
        template = msg_type(layout=labelled_layout(fields), data=array(self.typecode, [0] * n))
        raw = serialize_message(template)
        endian = '<' if raw[1] == 1 else '>'
        values = struct.Struct(f'{endian}{n}{self.typecode}')
        self._pack = values.pack
        self._unpack_from = values.unpack_from
        self.size = len(raw)
        data_at = len(raw) - values.size
        ndim, n_chars = struct.unpack_from(f'{endian}2I', raw, 4)
        label_end = 12 + n_chars
        self.dims_at = 4 + (label_end - 4 + 3) // 4 * 4  # alignment counts from byte 4
        self.head = raw[:label_end]
        self.dims = raw[self.dims_at:self.dims_at + 16]
        if (ndim != 1 or len(self.dims) != 16 or data_at - self.dims_at - 16 not in (0, 4)
                or struct.unpack(f'{endian}4I', self.dims) != (n, n, 0, n)):
            raise RuntimeError(f'unexpected CDR layout of a serialized {msg_type.__name__}')
        self.prefix = (self.head + bytes(self.dims_at - label_end) + self.dims
                       + bytes(data_at - self.dims_at - 16))
        probe = tuple(range(1, n + 1))
        back = deserialize_message(self.encode(probe), msg_type)
        if tuple(back.data) != probe or back.layout.dim[0].label != ','.join(fields):
            raise RuntimeError(f'hand-serialized {msg_type.__name__} does not round-trip')
        if self.decode(self.encode(probe)) != probe:
            raise RuntimeError(f'hand-deserialized {msg_type.__name__} does not round-trip')

    def matches(self, buf: bytes) -> bool:
        """Whether ``buf`` is a message of this layout (whatever its padding holds)."""
        return (len(buf) == self.size and buf.startswith(self.head)
                and buf.startswith(self.dims, self.dims_at))

    def encode(self, values: Sequence[float]) -> bytes:
        return self.prefix + self._pack(*values)

    def decode(self, buf: bytes) -> tuple | None:
        """The values of ``buf`` if it is this layout byte for byte up to the data, else None
        (then ``multiarray_values`` reads it)."""
        if (len(buf) == self.size and buf.startswith(self.head)  # matches(), inlined: this
                and buf.startswith(self.dims, self.dims_at)):   # runs for every message
            return self._unpack_from(buf, len(self.prefix))
        return None


def direct_call(dispatcher: Dispatcher) -> Callable[..., Any]:
    """The compiled entry point of a numba function that has one signature: a call without the
    dispatcher's type resolution (half of the call's ~0.3 us here). Only for callers that always
    pass arguments of that signature (the lanes, with their own arrays and the message's bytes);
    without exactly one signature, the dispatcher itself."""
    sigs = dispatcher.signatures
    if len(sigs) != 1:
        return dispatcher
    try:
        return dispatcher.overloads[sigs[0]].entry_point
    except (AttributeError, KeyError):  # another numba: the dispatcher does the same, slower
        return dispatcher


class ObservationReader:
    """``decode_observation`` for serialized observations, with a ``WireFormat`` fast path for
    each indicator count (what ``gridworld_sim`` sends); any other layout is read in full."""

    def __init__(self) -> None:
        wires = (WireFormat(Float64MultiArray, observation_fields(k))
                 for k in range(MAX_INDICATORS + 1))
        self._by_size = {w.size: w for w in wires}

    def __call__(self, buf: bytes) -> Observation:
        wire = self._by_size.get(len(buf))
        v = None if wire is None else wire.decode(buf)
        return observation_from_values(multiarray_values(buf, Float64MultiArray) if v is None
                                       else v)


class ActionReader:
    """``decode_action`` for serialized actions of one world, with a ``WireFormat`` fast path."""

    def __init__(self, width: int, height: int, n_indicators: int, n_actions: int = 4) -> None:
        self.wire = WireFormat(Int32MultiArray, ACTION_FIELDS)
        self.world = (width, height, n_indicators, n_actions)

    def __call__(self, buf: bytes) -> ActionRequest:
        v = self.wire.decode(buf)
        return action_from_values(multiarray_values(buf, Int32MultiArray) if v is None else v,
                                  *self.world)
