"""AIMM vision protocol: spec in docs/vision_protocol.md; codec, client, asyncio server and a
reference OpenCV vision server built from a job file of tools."""

PROTOCOL_VERSION = 1
DEFAULT_PORT = 5555
