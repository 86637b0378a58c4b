# A packet of camera events in a compact encoding.
std_msgs/Header header
uint32 height
uint32 width
# Sequence number, to detect lost packets.
uint64 seq
# Time base of the encoding (see the encoding's description).
uint64 time_base
# evt3, trigger, ...
string encoding
bool is_bigendian
uint8[] events
