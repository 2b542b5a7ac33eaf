"""Foxglove messages read back through Foxglove's official schemas.

foxglove-sdk's message classes encode to protobuf and carry their schema (a protobuf
FileDescriptorSet, `get_schema()`), the one Foxglove reads. A message that parses
under it, with the fields the test expects, is what Foxglove gets. (protobuf comes with
the `cluster` extra that `make` installs, through ray.)
"""

from __future__ import annotations

from functools import cache
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.json_format import MessageToDict
from google.protobuf.message import Message


@cache
def message_class(schema_name: str, schema_data: bytes) -> type[Message]:
    files = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def parse(schema_name: str, schema_data: bytes, data: bytes) -> Message:
    return message_class(schema_name, schema_data).FromString(data)


def decode_bytes(schema_name: str, schema_data: bytes, data: bytes) -> dict[str, Any]:
    """The message as a dict (protobuf's JSON mapping, field names as in the schema,
    fields at their default left out)."""
    return MessageToDict(parse(schema_name, schema_data, data),
                         preserving_proto_field_name=True)


def decode(message: Any) -> dict[str, Any]:
    """An SDK message object, encoded, and parsed back under its own schema."""
    schema = type(message).get_schema()
    assert schema.encoding == "protobuf"
    return decode_bytes(schema.name, bytes(schema.data), message.encode())
