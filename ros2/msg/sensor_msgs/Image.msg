# An uncompressed image; (0, 0) is the top-left corner.
std_msgs/Header header
uint32 height
uint32 width
# Pixel layout (rgb8, mono8, mono16, 32FC1, bgr8, yuv422_yuy2, ...).
string encoding
uint8 is_bigendian
# Bytes per row.
uint32 step
# step * height bytes.
uint8[] data
