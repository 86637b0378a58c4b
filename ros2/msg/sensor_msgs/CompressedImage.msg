# A compressed image.
std_msgs/Header header
# jpeg, png, ...
string format
uint8[] data
