"""Intel RealSense RGB-D cameras (optional extra: ``pip install aimm[realsense]``)."""
