# A point in time: seconds and nanoseconds since the clock's epoch.
int32 sec
# Nanoseconds within the second, [0, 1e9).
uint32 nanosec
