//! The `.msg` definitions, as the `ros2msg` schema encoding of MCAP and rosbag2 stores them: the
//! message's own definition first, then each type it uses (recursively, each once), every one
//! preceded by a line of 80 `=` and a line `MSG: pkg/Type` (rosbag2's
//! `LocalMessageDefinitionSource` layout, which `mcap-ros2-support` and `rosbags` parse).
//!
//! ```
//! use panoptes_ros2::schema;
//!
//! assert_eq!(schema::IMAGE.name, "sensor_msgs/msg/Image");
//! assert!(schema::IMAGE.definition.starts_with("# An uncompressed image"));
//! assert!(schema::IMAGE.definition.contains("\nMSG: std_msgs/Header\n"));
//! assert_eq!(schema::IMAGE.encoding, "ros2msg");
//! ```

/// A message type: its name and complete definition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Schema {
    /// `pkg/msg/Type`, as MCAP's schema name and rosbag2's topic type.
    pub name: &'static str,
    /// The complete `ros2msg` definition text.
    pub definition: &'static str,
    /// Always `ros2msg`.
    pub encoding: &'static str,
}

/// MCAP's message encoding of every type here.
pub const MESSAGE_ENCODING: &str = "cdr";

/// MCAP's schema encoding of every type here.
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// The separator line before each dependent definition (80 `=`), without its newline.
pub const SEPARATOR: &str =
    "================================================================================";

/// `"\n" + separator + "\nMSG: " + name + "\n" + the .msg file`.
macro_rules! dep {
    ($pkg:literal, $ty:literal) => {
        concat!(
            "\n",
            "================================================================================",
            "\nMSG: ",
            $pkg,
            "/",
            $ty,
            "\n",
            include_str!(concat!("../msg/", $pkg, "/", $ty, ".msg"))
        )
    };
}

macro_rules! own {
    ($pkg:literal, $ty:literal) => {
        include_str!(concat!("../msg/", $pkg, "/", $ty, ".msg"))
    };
}

const fn schema(name: &'static str, definition: &'static str) -> Schema {
    Schema {
        name,
        definition,
        encoding: SCHEMA_ENCODING,
    }
}

/// `builtin_interfaces/msg/Time`.
pub const TIME: Schema = schema(
    "builtin_interfaces/msg/Time",
    own!("builtin_interfaces", "Time"),
);

/// `std_msgs/msg/Header`.
pub const HEADER: Schema = schema(
    "std_msgs/msg/Header",
    concat!(
        own!("std_msgs", "Header"),
        dep!("builtin_interfaces", "Time")
    ),
);

/// `sensor_msgs/msg/Image`.
pub const IMAGE: Schema = schema(
    "sensor_msgs/msg/Image",
    concat!(
        own!("sensor_msgs", "Image"),
        dep!("std_msgs", "Header"),
        dep!("builtin_interfaces", "Time")
    ),
);

/// `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE: Schema = schema(
    "sensor_msgs/msg/CompressedImage",
    concat!(
        own!("sensor_msgs", "CompressedImage"),
        dep!("std_msgs", "Header"),
        dep!("builtin_interfaces", "Time")
    ),
);

/// `sensor_msgs/msg/RegionOfInterest`.
pub const REGION_OF_INTEREST: Schema = schema(
    "sensor_msgs/msg/RegionOfInterest",
    own!("sensor_msgs", "RegionOfInterest"),
);

/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: Schema = schema(
    "sensor_msgs/msg/CameraInfo",
    concat!(
        own!("sensor_msgs", "CameraInfo"),
        dep!("std_msgs", "Header"),
        dep!("builtin_interfaces", "Time"),
        dep!("sensor_msgs", "RegionOfInterest")
    ),
);

/// `geometry_msgs/msg/Quaternion`.
pub const QUATERNION: Schema = schema(
    "geometry_msgs/msg/Quaternion",
    own!("geometry_msgs", "Quaternion"),
);

/// `geometry_msgs/msg/Vector3`.
pub const VECTOR3: Schema = schema(
    "geometry_msgs/msg/Vector3",
    own!("geometry_msgs", "Vector3"),
);

/// `sensor_msgs/msg/Imu`.
pub const IMU: Schema = schema(
    "sensor_msgs/msg/Imu",
    concat!(
        own!("sensor_msgs", "Imu"),
        dep!("std_msgs", "Header"),
        dep!("builtin_interfaces", "Time"),
        dep!("geometry_msgs", "Quaternion"),
        dep!("geometry_msgs", "Vector3")
    ),
);

/// `foxglove_msgs/msg/CompressedVideo`.
pub const COMPRESSED_VIDEO: Schema = schema(
    "foxglove_msgs/msg/CompressedVideo",
    concat!(
        own!("foxglove_msgs", "CompressedVideo"),
        dep!("builtin_interfaces", "Time")
    ),
);

/// `event_camera_msgs/msg/EventPacket`.
pub const EVENT_PACKET: Schema = schema(
    "event_camera_msgs/msg/EventPacket",
    concat!(
        own!("event_camera_msgs", "EventPacket"),
        dep!("std_msgs", "Header"),
        dep!("builtin_interfaces", "Time")
    ),
);

/// Every schema of this crate.
pub const ALL: [Schema; 11] = [
    TIME,
    HEADER,
    IMAGE,
    COMPRESSED_IMAGE,
    REGION_OF_INTEREST,
    CAMERA_INFO,
    QUATERNION,
    VECTOR3,
    IMU,
    COMPRESSED_VIDEO,
    EVENT_PACKET,
];

#[cfg(test)]
mod tests {
    use super::*;

    /// The type names a definition's fields use (complex types only).
    fn field_types(text: &str) -> Vec<String> {
        const PRIMITIVES: [&str; 14] = [
            "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
            "int32", "uint32", "int64", "uint64", "string",
        ];
        text.lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .filter_map(|l| l.split_whitespace().next())
            .map(|t| t.split('[').next().unwrap_or(t).to_string())
            .filter(|t| !PRIMITIVES.contains(&t.as_str()))
            .collect()
    }

    #[test]
    fn every_definition_carries_each_type_it_uses_exactly_once() {
        for s in ALL {
            let sep = format!("\n{SEPARATOR}\nMSG: ");
            let mut parts = s.definition.split(sep.as_str());
            let own = parts.next().unwrap_or_default();
            let mut defined = vec![];
            let mut used = field_types(own);
            for part in parts {
                let (name, body) = part.split_once('\n').unwrap_or((part, ""));
                assert!(
                    !defined.contains(&name.to_string()),
                    "{}: {name} twice",
                    s.name
                );
                defined.push(name.to_string());
                used.extend(field_types(body));
            }
            for u in used {
                assert!(defined.contains(&u), "{}: {u} used but not defined", s.name);
            }
            assert!(s.name.contains("/msg/"));
            assert!(s.definition.ends_with('\n'));
        }
    }
}
