#!/usr/bin/env python3
"""KUKA FRI messages encoded and decoded by Google's protobuf for Python, for tests/kuka_fri.rs.

An implementation of proto/kuka_fri.proto that shares nothing with selfcal's: the .proto is
compiled by grpcio-tools' protoc (not protox), and the bytes are made and read by the protobuf
package (not prost, not selfcal's own codec). Requests come as one JSON array on stdin, the
replies go out as one JSON array on stdout:

  {"op": "encode", "type": "FRIMonitoringMessage", "message": {...}} -> {"hex": "..."}
  {"op": "decode", "type": "FRICommandMessage", "hex": "..."}       -> {"message": {...}}
  {"op": "frame", "hex": "..."}  -> {"hex": "..."}  (FRI 2.7: fixed32 length, message, CRC-32)

Messages are protobuf's JSON mapping with the .proto's field names and enums as numbers.
"""

import json
import os
import struct
import sys
import tempfile
import zlib

from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory
from grpc_tools import protoc

PACKAGE = "selfcal.kuka_fri"


def message_classes():
    proto_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "proto")
    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "kuka_fri.pb")
        status = protoc.main(
            ["protoc", f"-I{proto_dir}", f"--descriptor_set_out={out}", "kuka_fri.proto"]
        )
        if status != 0:
            sys.exit(f"protoc failed on kuka_fri.proto ({status})")
        with open(out, "rb") as f:
            files = descriptor_pb2.FileDescriptorSet.FromString(f.read())
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return lambda name: message_factory.GetMessageClass(
        pool.FindMessageTypeByName(f"{PACKAGE}.{name}")
    )


def main():
    cls = message_classes()
    replies = []
    for request in json.load(sys.stdin):
        op = request["op"]
        if op == "encode":
            message = json_format.ParseDict(request["message"], cls(request["type"])())
            replies.append({"hex": message.SerializeToString().hex()})
        elif op == "decode":
            message = cls(request["type"]).FromString(bytes.fromhex(request["hex"]))
            replies.append(
                {
                    "message": json_format.MessageToDict(
                        message,
                        preserving_proto_field_name=True,
                        use_integers_for_enums=True,
                    )
                }
            )
        elif op == "frame":
            body = bytes.fromhex(request["hex"])
            framed = struct.pack("<I", len(body)) + body + struct.pack("<I", zlib.crc32(body))
            replies.append({"hex": framed.hex()})
        else:
            sys.exit(f"unknown op {op!r}")
    json.dump(replies, sys.stdout)


if __name__ == "__main__":
    main()
