"""VISCA bytes, pure (no I/O).

Commands are ``8x ... FF`` (x = camera address 1..7). Replies: ACK ``y0 4z FF``, completion
``y0 5z FF`` (z = socket), errors ``y0 6z EE FF`` with EE = 02 syntax, 03 buffer full,
04 cancelled, 05 no socket, 41 not executable; y = address + 8. Zoom position travels as four
nibbles ``0p 0q 0r 0s``.
"""

from __future__ import annotations

from dataclasses import dataclass

ERRORS = {
    0x01: "message length error",
    0x02: "syntax error",
    0x03: "command buffer full",
    0x04: "command cancelled",
    0x05: "no socket (to be cancelled)",
    0x41: "command not executable in the current mode",
}


def nibbles(value: int) -> bytes:
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"VISCA value out of range: {value}")
    return bytes([(value >> 12) & 0xF, (value >> 8) & 0xF, (value >> 4) & 0xF, value & 0xF])


def from_nibbles(data: bytes) -> int:
    if len(data) != 4 or any(b > 0x0F for b in data):
        raise ValueError(f"bad VISCA nibbles: {data.hex(' ')}")
    return (data[0] << 12) | (data[1] << 8) | (data[2] << 4) | data[3]


def zoom_direct(position: int, address: int = 1) -> bytes:
    return bytes([0x80 | address, 0x01, 0x04, 0x47]) + nibbles(position) + b"\xff"


def zoom_stop(address: int = 1) -> bytes:
    return bytes([0x80 | address, 0x01, 0x04, 0x07, 0x00, 0xFF])


def zoom_position_inquiry(address: int = 1) -> bytes:
    return bytes([0x80 | address, 0x09, 0x04, 0x47, 0xFF])


def if_clear(address: int = 1) -> bytes:
    return bytes([0x80 | address, 0x01, 0x00, 0x01, 0xFF])


def version_inquiry(address: int = 1) -> bytes:
    return bytes([0x80 | address, 0x09, 0x00, 0x02, 0xFF])


@dataclass(frozen=True)
class Reply:
    kind: str  # "ack" | "completion" | "error" | "inquiry"
    address: int
    socket: int = 0
    error: int | None = None
    payload: bytes = b""

    @property
    def error_message(self) -> str:
        return ERRORS.get(self.error or 0, f"error 0x{self.error or 0:02X}")


def parse_reply(packet: bytes) -> Reply:
    """Parse one reply packet (ending in FF)."""
    if len(packet) < 3 or packet[-1] != 0xFF or not 0x90 <= packet[0] <= 0xF0 or packet[0] & 0x0F:
        raise ValueError(f"not a VISCA reply: {packet.hex(' ')}")
    address = (packet[0] >> 4) - 8
    kind_nibble, socket = packet[1] >> 4, packet[1] & 0x0F
    if kind_nibble == 0x4 and len(packet) == 3:
        return Reply("ack", address, socket)
    if kind_nibble == 0x5 and len(packet) == 3:
        return Reply("completion", address, socket)
    if kind_nibble == 0x5:
        return Reply("inquiry", address, socket, payload=packet[2:-1])
    if kind_nibble == 0x6 and len(packet) == 4:
        return Reply("error", address, socket, error=packet[2])
    raise ValueError(f"unknown VISCA reply: {packet.hex(' ')}")


def split_packets(buffer: bytearray) -> list[bytes]:
    """Take every complete packet (ending in FF) out of ``buffer``."""
    out = []
    while True:
        i = buffer.find(b"\xff")
        if i < 0:
            return out
        out.append(bytes(buffer[: i + 1]))
        del buffer[: i + 1]
