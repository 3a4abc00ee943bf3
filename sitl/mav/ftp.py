"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), refused at once: this SITL has no files.

Ground stations try FTP before the parameter protocol (MAVProxy opens ``@PARAM/param.pck``): without an answer
each request times out and retries for seconds before they fall back to PARAM_REQUEST_LIST. Every request is
answered on its link, immediately, as an ArduPilot FTP server answers an error: a NAK with the request's session,
``seq`` + 1 and its opcode in ``req_opcode``, one error byte: ``FileNotFound`` for the operations that name a file
or directory, ``UnknownCommand`` for the others. TerminateSession and ResetSessions are ACKed (there is nothing
to close). AUTOPILOT_VERSION does not claim MAV_PROTOCOL_CAPABILITY_FTP.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from flightcore.wire import mavlink
from sitl.mav.links import Link

HEADER = struct.Struct("<HBBBBBBI")
"""seq, session, opcode, size, req_opcode, burst_complete, padding, offset."""
PAYLOAD_LEN = 251
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_ACK = 128
OP_NAK = 129
FILE_OPS = frozenset({3, 4, 6, 8, 9, 10, 11, 12, 13, 14, 16})
"""ListDirectory, OpenFileRO, CreateFile, RemoveFile, CreateDirectory, RemoveDirectory, OpenFileWO, TruncateFile,
Rename, CalcFileCRC32, ListDirectoryWithTime."""
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10
SEQ_MASK = 0xFFFF


def reply(request: bytes | list[int]) -> bytes | None:
    """The answer payload to one request payload (None if it is too short to have a header)."""
    data = bytes(request)
    if len(data) < HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = HEADER.unpack_from(data)
    if opcode in (OP_ACK, OP_NAK):
        return None  # a reply (from another server on the link): not ours to answer
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        body, op = b"", OP_ACK
    else:
        body, op = bytes((ERR_FILE_NOT_FOUND if opcode in FILE_OPS else ERR_UNKNOWN_COMMAND,)), OP_NAK
    out = HEADER.pack((seq + 1) & SEQ_MASK, session, op, len(body), opcode, 0, 0, 0) + body
    return out.ljust(PAYLOAD_LEN, b"\x00")


class FtpHandlers:
    """FILE_TRANSFER_PROTOCOL requests, answered on the asking link; ``refused`` counts them."""

    def __init__(self) -> None:
        self.refused = 0

    def handlers(self) -> dict[str, Callable[[Link, Any], None]]:
        return {"FILE_TRANSFER_PROTOCOL": self.on_file_transfer}

    def on_file_transfer(self, link: Link, m: Any) -> None:
        if m.target_component not in (0, link.enc.srcComponent):
            return
        out = reply(m.payload)
        if out is None:
            return
        self.refused += 1
        link.queue(
            mavlink.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), list(out))
        )
