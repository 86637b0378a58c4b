//! Machine-readable layouts of the wire types, so that clients in other languages (the Python
//! ctypes definitions) can be checked against the Rust ones instead of drifting.

use crate::{
    Event, EventPacketHeader, FrameHeader, ImuSample, RawPacketHeader, StatusHeader, Trigger,
};
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// One field of a wire type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldLayout {
    /// Field name as in Rust.
    pub name: &'static str,
    /// Byte offset from the start of the struct.
    pub offset: u64,
    /// Size in bytes.
    pub size: u64,
    /// Scalar type, numpy-style (`"u64"`, `"i64"`, `"f32"`, `"u8[3]"`).
    pub ty: &'static str,
}

/// The layout of one wire type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeLayout {
    /// Rust type name (`"FrameHeader"`).
    pub rust_name: &'static str,
    /// The iceoryx2 `#[type_name]` (`"panoptes::FrameHeader.v3"`).
    pub type_name: &'static str,
    /// `size_of`.
    pub size: u64,
    /// `align_of`.
    pub align: u64,
    /// Fields in declaration order.
    pub fields: Vec<FieldLayout>,
}

macro_rules! layout {
    ($ty:ident { $($field:ident : $fty:literal),* $(,)? }) => {{
        #[allow(unused_variables, reason = "only used to measure field sizes")]
        fn size_of_field<T, F>(_: impl Fn(&T) -> &F) -> u64 {
            core::mem::size_of::<F>() as u64
        }
        TypeLayout {
            rust_name: stringify!($ty),
            type_name: type_name_of::<$ty>(),
            size: core::mem::size_of::<$ty>() as u64,
            align: core::mem::align_of::<$ty>() as u64,
            fields: vec![$(FieldLayout {
                name: stringify!($field),
                offset: core::mem::offset_of!($ty, $field) as u64,
                size: size_of_field(|v: &$ty| &v.$field),
                ty: $fty,
            }),*],
        }
    }};
}

#[expect(unsafe_code, reason = "ZeroCopySend::type_name is an unsafe fn")]
fn type_name_of<T: ZeroCopySend>() -> &'static str {
    // SAFETY: calling `type_name` has no preconditions; it is unsafe only to implement.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// Layouts of every wire type.
#[must_use]
pub fn all() -> Vec<TypeLayout> {
    vec![
        layout!(FrameHeader {
            seq: "u64",
            t_us: "i64",
            host_ns: "u64",
            payload_len: "u64",
            dropped_before: "u64",
            width: "u32",
            height: "u32",
            stride: "u32",
            pixel_format: "u32",
            exposure_us: "u32",
            flags: "u32",
            planes: "u32",
            reserved: "u32",
            t_end_us: "i64",
            t_host_ns: "u64",
            arrival_ns: "u64",
        }),
        layout!(EventPacketHeader {
            seq: "u64",
            count: "u64",
            t_first_us: "i64",
            t_last_us: "i64",
            host_ns: "u64",
            dropped_before: "u64",
            width: "u32",
            height: "u32",
            flags: "u32",
            reserved: "u32",
            t_host_ns: "u64",
            arrival_ns: "u64",
        }),
        layout!(RawPacketHeader {
            seq: "u64",
            host_ns: "u64",
            t_first_us: "i64",
            t_last_us: "i64",
            len: "u64",
            format: "u32",
            width: "u32",
            height: "u32",
            flags: "u32",
            t_host_ns: "u64",
            arrival_ns: "u64",
        }),
        layout!(Event {
            t: "i64",
            x: "u16",
            y: "u16",
            p: "u8",
            pad: "u8[3]",
        }),
        layout!(ImuSample {
            t_us: "i64",
            accel_g: "f32[3]",
            gyro_dps: "f32[3]",
            temperature_c: "f32",
            reserved: "u32",
        }),
        layout!(Trigger {
            t_us: "i64",
            channel: "u32",
            value: "u32",
        }),
        layout!(StatusHeader {
            seq: "u64",
            host_ns: "u64",
            len: "u64",
        }),
    ]
}

/// The layouts as a JSON array (no serde dependency: the format is fixed and tiny).
#[must_use]
pub fn to_json() -> String {
    let mut out = String::from("[");
    for (i, t) in all().iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(&format!(
            "{{\"rust_name\":\"{}\",\"type_name\":\"{}\",\"size\":{},\"align\":{},\"fields\":[",
            t.rust_name, t.type_name, t.size, t.align
        ));
        for (j, f) in t.fields.iter().enumerate() {
            if j > 0 {
                out.push(',');
            }
            out.push_str(&format!(
                "{{\"name\":\"{}\",\"offset\":{},\"size\":{},\"type\":\"{}\"}}",
                f.name, f.offset, f.size, f.ty
            ));
        }
        out.push_str("]}");
    }
    out.push(']');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn find(name: &str) -> TypeLayout {
        all()
            .into_iter()
            .find(|t| t.rust_name == name)
            .unwrap_or_else(|| panic!("no layout for {name}"))
    }

    fn offsets(t: &TypeLayout) -> Vec<(&'static str, u64)> {
        t.fields.iter().map(|f| (f.name, f.offset)).collect()
    }

    #[test]
    fn event_is_16_bytes_with_contract_offsets() {
        let t = find("Event");
        assert_eq!((t.size, t.align), (16, 8));
        assert_eq!(
            offsets(&t),
            vec![("t", 0), ("x", 8), ("y", 10), ("p", 12), ("pad", 13)]
        );
        assert_eq!(t.type_name, "panoptes::Event.v1");
    }

    #[test]
    fn frame_header_layout() {
        let t = find("FrameHeader");
        assert_eq!((t.size, t.align), (96, 8));
        assert_eq!(
            offsets(&t),
            vec![
                ("seq", 0),
                ("t_us", 8),
                ("host_ns", 16),
                ("payload_len", 24),
                ("dropped_before", 32),
                ("width", 40),
                ("height", 44),
                ("stride", 48),
                ("pixel_format", 52),
                ("exposure_us", 56),
                ("flags", 60),
                ("planes", 64),
                ("reserved", 68),
                ("t_end_us", 72),
                ("t_host_ns", 80),
                ("arrival_ns", 88),
            ]
        );
    }

    #[test]
    fn event_packet_header_layout() {
        let t = find("EventPacketHeader");
        assert_eq!((t.size, t.align), (80, 8));
        assert_eq!(
            offsets(&t),
            vec![
                ("seq", 0),
                ("count", 8),
                ("t_first_us", 16),
                ("t_last_us", 24),
                ("host_ns", 32),
                ("dropped_before", 40),
                ("width", 48),
                ("height", 52),
                ("flags", 56),
                ("reserved", 60),
                ("t_host_ns", 64),
                ("arrival_ns", 72),
            ]
        );
    }

    #[test]
    fn raw_and_small_types_layout() {
        let raw = find("RawPacketHeader");
        assert_eq!((raw.size, raw.align), (72, 8));
        assert_eq!(raw.fields.last().map(|f| f.offset), Some(64));
        assert_eq!((find("ImuSample").size, find("Trigger").size), (40, 16));
        assert_eq!(find("StatusHeader").size, 24);
    }

    #[test]
    fn fields_tile_the_struct_without_gaps() {
        for t in all() {
            let mut end = 0;
            for f in &t.fields {
                assert_eq!(
                    f.offset, end,
                    "{}.{} has a gap before it",
                    t.rust_name, f.name
                );
                end = f.offset + f.size;
            }
            assert_eq!(end, t.size, "{} has tail padding", t.rust_name);
            assert!(t.type_name.starts_with("panoptes::") && t.type_name.contains(".v"));
        }
    }

    #[test]
    fn json_names_every_type() {
        let j = to_json();
        for t in all() {
            assert!(j.contains(t.type_name));
        }
    }
}
