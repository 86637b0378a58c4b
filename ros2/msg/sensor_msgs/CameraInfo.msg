# Calibration of a camera: intrinsics, distortion, rectification, projection.
std_msgs/Header header
uint32 height
uint32 width
# plumb_bob, rational_polynomial, equidistant, ...
string distortion_model
float64[] d
# Intrinsic matrix, row-major 3x3.
float64[9] k
# Rectification rotation, row-major 3x3.
float64[9] r
# Projection matrix, row-major 3x4.
float64[12] p
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi
