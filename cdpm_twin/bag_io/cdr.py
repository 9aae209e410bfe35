"""Exact CDR bytes of a message.

``rclpy.serialization.serialize_message`` (rmw_fastrtps, these Jazzy wheels) returns a
buffer as long as Fast DDS's *estimated* size: it may end with up to tens of bytes of
uninitialised memory after the real message. Messages received from DDS (``raw=True``
subscriptions, what the recorder stores) are exact. rosbags refuses messages with more than
3 trailing bytes ("CDR message size mismatch"), so anything that writes a bag from messages
serialised in-process should go through :func:`serialize` (or :func:`exact_cdr`).
"""
from __future__ import annotations

from .msgdefs import typestore


def cdr_length(data: bytes, typename: str) -> int:
    """Length [bytes] of the CDR message at the start of ``data`` (encapsulation included),
    found by decoding it with rosbags. Raises ValueError if it does not decode."""
    if len(data) < 4 or bytes(data[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise ValueError('not a plain CDR message')
    store = typestore()
    msgdef = store.get_msgdef(typename)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        _msg, pos = func(memoryview(data)[4:], 0, msgdef.cls, store)
    except Exception as exc:
        raise ValueError(f'{typename} does not decode: {exc}') from exc
    return 4 + pos


def exact_cdr(data: bytes, typename: str) -> bytes:
    """``data`` without trailing bytes past the end of the message."""
    n = cdr_length(data, typename)
    return bytes(data[:n]) if n < len(data) else bytes(data)


def typename_of(msg) -> str:
    """``pkg/msg/Type`` of an rclpy message object."""
    module = type(msg).__module__.split('.')  # e.g. sensor_msgs.msg._joint_state
    return f'{module[0]}/{module[1]}/{type(msg).__name__}'


def serialize(msg) -> bytes:
    """Exact CDR bytes of an rclpy message (imports rclpy.serialization on first use)."""
    from rclpy.serialization import serialize_message
    return exact_cdr(serialize_message(msg), typename_of(msg))
