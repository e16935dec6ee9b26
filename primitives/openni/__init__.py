"""OpenNI2 RGB-D cameras: Asus Xtion, Kinect (as in the seed paper). Optional extra."""
