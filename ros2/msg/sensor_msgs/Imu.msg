# An inertial measurement; a covariance whose first element is -1 means unknown.
std_msgs/Header header
geometry_msgs/Quaternion orientation
float64[9] orientation_covariance
# rad/s
geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance
# m/s^2
geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance
