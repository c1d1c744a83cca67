"""The mock's MAVLink FTP answers: a server with an empty, read-only file system.

Ground stations ask an autopilot for files over MAVLink FTP (FILE_TRANSFER_PROTOCOL):
MAVProxy's ``param fetch`` first asks for ``@PARAM/param.pck`` (ArduPilot's packed
parameter file) and falls back to PARAM_REQUEST_LIST only when that fails; QGC asks
for component metadata. A vehicle that stays silent costs each of them its FTP
timeouts (MAVProxy: about 10 s per fetch); one that answers lets them fall back at
once. The mock holds no files (and advertises no MAV_PROTOCOL_CAPABILITY_FTP), so it
answers every request as a server on an empty, read-only file system would:

* TerminateSession, ResetSessions: ACK (there is nothing to close);
* opening, listing, checksumming or removing a path: NAK FileNotFound;
* creating or writing anything: NAK FileProtected;
* reading or writing in a session: NAK InvalidSession (no session was ever opened);
* any other opcode: NAK UnknownCommand.

Payload layout (MAVLink FTP): seq_number uint16, session, opcode, size, req_opcode,
burst_complete, padding (uint8 each), offset uint32, then ``size`` bytes of data, all
little-endian; a reply carries the request's seq_number + 1, its session and its
opcode as ``req_opcode``, and a NAK's data is the error code.
"""

from __future__ import annotations

import struct

__all__ = ["PAYLOAD_LEN", "reply"]

PAYLOAD_LEN = 251
"""Length of FILE_TRANSFER_PROTOCOL.payload."""

_HEAD = struct.Struct("<HBBBBBBI")

# opcodes
TERMINATE_SESSION, RESET_SESSIONS, LIST_DIRECTORY, OPEN_FILE_RO, READ_FILE = 1, 2, 3, 4, 5
CREATE_FILE, WRITE_FILE, REMOVE_FILE, CREATE_DIRECTORY, REMOVE_DIRECTORY = 6, 7, 8, 9, 10
OPEN_FILE_WO, TRUNCATE_FILE, RENAME, CALC_FILE_CRC32, BURST_READ_FILE = 11, 12, 13, 14, 15
LIST_DIRECTORY_WITH_TIME = 16
ACK, NAK = 128, 129

# NAK error codes
ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 4, 7, 9, 10

_NAK_FOR = {
    **dict.fromkeys(
        (
            LIST_DIRECTORY,
            LIST_DIRECTORY_WITH_TIME,
            OPEN_FILE_RO,
            CALC_FILE_CRC32,
            REMOVE_FILE,
            REMOVE_DIRECTORY,
            RENAME,
        ),
        ERR_FILE_NOT_FOUND,
    ),
    **dict.fromkeys((CREATE_FILE, OPEN_FILE_WO, CREATE_DIRECTORY, TRUNCATE_FILE), ERR_FILE_PROTECTED),
    **dict.fromkeys((READ_FILE, BURST_READ_FILE, WRITE_FILE), ERR_INVALID_SESSION),
}


def reply(request: bytes) -> bytes | None:
    """The reply payload (:data:`PAYLOAD_LEN` bytes) to the FTP request ``request`` (a
    FILE_TRANSFER_PROTOCOL payload), or None for what needs none (a reply, a payload
    too short for the header)."""
    if len(request) < _HEAD.size:
        return None
    seq, session, opcode, *_ = _HEAD.unpack_from(request)
    if opcode in (ACK, NAK):
        return None
    if opcode in (TERMINATE_SESSION, RESET_SESSIONS):
        result, data = ACK, b""
    else:
        result, data = NAK, bytes((_NAK_FOR.get(opcode, ERR_UNKNOWN_COMMAND),))
    head = _HEAD.pack((seq + 1) & 0xFFFF, session, result, len(data), opcode, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_LEN, b"\0")
