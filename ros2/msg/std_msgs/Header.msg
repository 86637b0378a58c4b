# Time and coordinate frame of stamped data.
builtin_interfaces/Time stamp
# The coordinate frame (for panoptes: the source or plugin name).
string frame_id
