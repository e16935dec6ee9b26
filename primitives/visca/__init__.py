"""VISCA zoom cameras: zoom over serial (pyserial), frames over OpenCV VideoCapture.

``protocol`` is the pure byte layer, ``camera`` the ZoomCamera backend, ``emulator`` a VISCA
camera emulator on a serial port for tests (a socat pty pair).
"""
