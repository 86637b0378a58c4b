# One frame of a compressed video bitstream.
builtin_interfaces/Time timestamp
string frame_id
# For h264: one access unit in Annex B, keyframes carrying SPS and PPS.
uint8[] data
# h264, h265, vp9, av1
string format
