"""Replay backends: recorded frames stand in for a camera, so vision skills run offline.

``frames``  a frame source for colour cameras: a V4L2 device, a video file or an image folder
``rgbd``    an RGB-D camera replaying a recorded colour/depth PNG folder
"""
