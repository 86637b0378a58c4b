"""The wire types of panoptes as ctypes structures and numpy dtypes.

These mirror ``proto/src/lib.rs`` (``#[repr(C)]`` types with versioned ``#[type_name]``s).
``tests/test_layouts.py`` compares them, field by field, with the layouts the Rust side exports
(``cargo run -p panoptes-proto --example layouts``), so they cannot drift silently: a changed
Rust type changes its type name's version, and iceoryx2 then refuses to open the service with
the old Python definition instead of misreading bytes.
"""

import ctypes

import numpy as np

u8, u16, u32, u64, i64, f32 = (
    ctypes.c_uint8,
    ctypes.c_uint16,
    ctypes.c_uint32,
    ctypes.c_uint64,
    ctypes.c_int64,
    ctypes.c_float,
)


class _Wire(ctypes.Structure):
    """Base of the wire structures: iceoryx2's Python binding reads ``type_name()``."""

    _type_name = ""

    @classmethod
    def type_name(cls) -> str:
        return cls._type_name

    def to_dict(self) -> dict:
        out = {}
        for name, _ty in self._fields_:
            v = getattr(self, name)
            out[name] = list(v) if isinstance(v, ctypes.Array) else v
        return out

    def __repr__(self) -> str:
        fields = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items())
        return f"{type(self).__name__}({fields})"


class FrameHeader(_Wire):
    """User header of a ``frames`` service; payload ``[u8]`` of ``payload_len`` bytes."""

    _type_name = "panoptes::FrameHeader.v3"
    _fields_ = [
        ("seq", u64),
        ("t_us", i64),
        ("host_ns", u64),
        ("payload_len", u64),
        ("dropped_before", u64),
        ("width", u32),
        ("height", u32),
        ("stride", u32),
        ("pixel_format", u32),
        ("exposure_us", u32),
        ("flags", u32),
        ("planes", u32),
        ("reserved", u32),
        ("t_end_us", i64),
        ("t_host_ns", u64),
        ("arrival_ns", u64),
    ]


class EventPacketHeader(_Wire):
    """User header of ``events``, ``imu`` and ``triggers`` services; ``count`` elements."""

    _type_name = "panoptes::EventPacketHeader.v2"
    _fields_ = [
        ("seq", u64),
        ("count", u64),
        ("t_first_us", i64),
        ("t_last_us", i64),
        ("host_ns", u64),
        ("dropped_before", u64),
        ("width", u32),
        ("height", u32),
        ("flags", u32),
        ("reserved", u32),
        ("t_host_ns", u64),
        ("arrival_ns", u64),
    ]


class RawPacketHeader(_Wire):
    """User header of a ``raw`` service; payload ``[u8]`` of ``len`` bytes of sensor words."""

    _type_name = "panoptes::RawPacketHeader.v2"
    _fields_ = [
        ("seq", u64),
        ("host_ns", u64),
        ("t_first_us", i64),
        ("t_last_us", i64),
        ("len", u64),
        ("format", u32),
        ("width", u32),
        ("height", u32),
        ("flags", u32),
        ("t_host_ns", u64),
        ("arrival_ns", u64),
    ]


class Event(_Wire):
    """One change-detection event (16 bytes)."""

    _type_name = "panoptes::Event.v1"
    _fields_ = [("t", i64), ("x", u16), ("y", u16), ("p", u8), ("pad", u8 * 3)]


class ImuSample(_Wire):
    """One inertial sample (40 bytes)."""

    _type_name = "panoptes::ImuSample.v1"
    _fields_ = [
        ("t_us", i64),
        ("accel_g", f32 * 3),
        ("gyro_dps", f32 * 3),
        ("temperature_c", f32),
        ("reserved", u32),
    ]


class Trigger(_Wire):
    """One external trigger edge (16 bytes)."""

    _type_name = "panoptes::Trigger.v1"
    _fields_ = [("t_us", i64), ("channel", u32), ("value", u32)]


class StatusHeader(_Wire):
    """User header of ``panoptes/daemon/status``; payload ``len`` bytes of UTF-8 JSON."""

    _type_name = "panoptes::StatusHeader.v1"
    _fields_ = [("seq", u64), ("host_ns", u64), ("len", u64)]


#: Every wire type, by Rust name (what ``layout::all()`` calls ``rust_name``).
WIRE_TYPES = {
    t.__name__: t
    for t in (
        FrameHeader,
        EventPacketHeader,
        RawPacketHeader,
        Event,
        ImuSample,
        Trigger,
        StatusHeader,
    )
}

#: numpy dtype of an event packet's payload: fields t <i8, x <u2, y <u2, p u1, 3 pad bytes.
EVENT_DTYPE = np.dtype(
    {
        "names": ["t", "x", "y", "p"],
        "formats": ["<i8", "<u2", "<u2", "u1"],
        "offsets": [0, 8, 10, 12],
        "itemsize": 16,
    }
)

#: numpy dtype of an ``imu`` packet's payload.
IMU_DTYPE = np.dtype(
    {
        "names": ["t_us", "accel_g", "gyro_dps", "temperature_c"],
        "formats": ["<i8", ("<f4", (3,)), ("<f4", (3,)), "<f4"],
        "offsets": [0, 8, 20, 32],
        "itemsize": 40,
    }
)

#: numpy dtype of a ``triggers`` packet's payload.
TRIGGER_DTYPE = np.dtype(
    {
        "names": ["t_us", "channel", "value"],
        "formats": ["<i8", "<u4", "<u4"],
        "offsets": [0, 8, 12],
        "itemsize": 16,
    }
)


class PixelFormat:
    """Pixel-format codes of ``FrameHeader.pixel_format`` (``panoptes_proto::pixel_format``)."""

    UNKNOWN = 0
    GRAY8 = 1
    RGB8 = 2
    RGBA8 = 3
    BGR8 = 4
    YUYV = 5
    NV12 = 6
    GRAY16 = 7
    F32 = 8
    U16 = 9
    MJPEG = 16
    H264 = 17

    NAMES = {
        1: "gray8",
        2: "rgb8",
        3: "rgba8",
        4: "bgr8",
        5: "yuyv",
        6: "nv12",
        7: "gray16",
        8: "f32",
        9: "u16",
        16: "mjpeg",
        17: "h264",
    }

    #: Packed formats: (numpy dtype, channels per pixel; 0 = no channel axis).
    PACKED = {
        1: (np.dtype("u1"), 0),
        2: (np.dtype("u1"), 3),
        3: (np.dtype("u1"), 4),
        4: (np.dtype("u1"), 3),
        5: (np.dtype("u1"), 2),
        7: (np.dtype("<u2"), 0),
        8: (np.dtype("<f4"), 0),
        9: (np.dtype("<u2"), 0),
    }

    @classmethod
    def name(cls, code: int) -> str:
        return cls.NAMES.get(code, "unknown")


class RawFormat:
    """Raw-format codes of ``RawPacketHeader.format`` (``panoptes_proto::raw_format``)."""

    UNKNOWN = 0
    EVT2 = 1
    EVT21 = 2
    EVT21_LEGACY = 3
    EVT3 = 4
    DAVIS_USB = 5
    TEST_PATTERN = 15
    MJPEG = 16
    H264 = 17

    NAMES = {
        1: "evt2",
        2: "evt21",
        3: "evt21-legacy",
        4: "evt3",
        5: "davis-usb",
        15: "test-pattern",
        16: "mjpeg",
        17: "h264",
    }

    #: numpy dtype of one sensor word, by format.
    WORDS = {
        1: np.dtype("<u4"),
        2: np.dtype("<u8"),
        3: np.dtype("<u8"),
        4: np.dtype("<u2"),
        5: np.dtype("<u2"),
    }

    @classmethod
    def name(cls, code: int) -> str:
        return cls.NAMES.get(code, "unknown")


class Flags:
    """Bits of the headers' ``flags`` (``panoptes_proto::flags``)."""

    TEST_PATTERN = 1 << 0
    FIRST_AFTER_OVERFLOW = 1 << 1
    #: A plugin's output computed from incomplete input (the plugin fell behind its input).
    INPUT_LOST = 1 << 2


def field_type_name(ty) -> str:
    """The layout export's type string of a ctypes field type (``"u64"``, ``"f32[3]"``)."""
    if issubclass(ty, ctypes.Array):
        return f"{field_type_name(ty._type_)}[{ty._length_}]"
    kinds = {
        ctypes.c_uint8: "u8",
        ctypes.c_uint16: "u16",
        ctypes.c_uint32: "u32",
        ctypes.c_uint64: "u64",
        ctypes.c_int8: "i8",
        ctypes.c_int16: "i16",
        ctypes.c_int32: "i32",
        ctypes.c_int64: "i64",
        ctypes.c_float: "f32",
        ctypes.c_double: "f64",
    }
    return kinds.get(ty, ty.__name__)


def layout_of(ty) -> dict:
    """The layout of a wire structure in the format of ``panoptes_proto::layout::to_json()``."""
    return {
        "rust_name": ty.__name__,
        "type_name": ty.type_name(),
        "size": ctypes.sizeof(ty),
        "align": ctypes.alignment(ty),
        "fields": [
            {
                "name": name,
                "offset": getattr(ty, name).offset,
                "size": getattr(ty, name).size,
                "type": field_type_name(fty),
            }
            for name, fty in ty._fields_
        ],
    }
