"""Image-side vision helpers used by calibration and skills (no devices, no network).

Why a package of its own: QR decoding is needed by the CLI (`aimm qr decode`), by the QR frame
calibration and by skills, and must degrade gracefully where the system library libzbar is
missing (OpenCV's detectors take over).
"""

from aimm.vision.qr import QRDetection, decode_qr, refine_corners, zbar_available

__all__ = ["QRDetection", "decode_qr", "refine_corners", "zbar_available"]
