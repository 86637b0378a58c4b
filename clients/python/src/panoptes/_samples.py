"""Received samples: header fields as attributes, payloads as zero-copy numpy views.

Lifetime rules (the numpy views must never read memory iceoryx2 has recycled):

* A sample holds its iceoryx2 sample through a ``_Lease``. Every numpy view of the payload
  references that lease through its ``base`` chain, so the shared-memory chunk is returned to
  the publisher only when the sample was released *and* no view of it is left: a view can
  never see recycled memory, whatever happens to it (``np.asarray``, slicing, C extensions).
* ``Sample.release()`` (or leaving ``with sample:``) marks the lease released. From then on the
  sample's payload accessors raise :class:`SampleReleasedError`, and so does every use of the
  views it handed out (:class:`SampleArray`: indexing, ufuncs, numpy functions, ``repr``,
  ``copy``, ``tobytes``, ...). The header fields stay readable: they were copied at receive.
* ``arr.copy()`` (or ``np.array(arr)``) made before release is ordinary memory and outlives
  the sample.
"""

from __future__ import annotations

import ctypes

import numpy as np

from ._types import (
    EVENT_DTYPE,
    IMU_DTYPE,
    TRIGGER_DTYPE,
    PixelFormat,
    RawFormat,
)


class SampleReleasedError(ValueError):
    """A sample's payload (or a numpy view of it) was used after the sample was released."""


class _Lease:
    """Owns one iceoryx2 sample; deletes it when the last reference goes away."""

    __slots__ = ("_sample", "address", "nbytes", "released", "service", "__weakref__")

    def __init__(self, sample, address: int, nbytes: int, service: str):
        self._sample = sample
        self.address = address
        self.nbytes = nbytes
        self.released = False
        self.service = service

    def check(self) -> None:
        if self.released:
            raise SampleReleasedError(
                f"a sample of {self.service} was used after release(); copy what you keep "
                "(arr.copy()) while the sample is held"
            )

    def contains(self, address: int) -> bool:
        return self.address <= address < self.address + max(self.nbytes, 1)

    def __del__(self):
        sample, self._sample = self._sample, None
        if sample is not None:
            try:
                sample.delete()
            except Exception:  # noqa: BLE001 - interpreter shutdown: nothing left to free
                pass


def _check_args(args) -> None:
    for a in args:
        if isinstance(a, SampleArray):
            a._check()
        elif isinstance(a, (list, tuple)):
            for b in a:
                if isinstance(b, SampleArray):
                    b._check()


def _plain(x):
    if isinstance(x, SampleArray):
        x._check()
        return x.view(np.ndarray)
    if isinstance(x, tuple):
        return tuple(_plain(v) for v in x)
    return x


class SampleArray(np.ndarray):
    """A read-only numpy view into a received sample's shared memory.

    It behaves as an ``np.ndarray`` while its sample is held and raises
    :class:`SampleReleasedError` on use after the sample's release. Views derived from it
    (slices, fields, reshapes, transposes) are ``SampleArray`` too; results that live in new
    memory (ufunc results, ``copy()``, ``astype()``) are plain arrays.
    """

    _lease: _Lease | None = None

    def __array_finalize__(self, obj):
        lease = getattr(obj, "_lease", None)
        if lease is not None and not lease.contains(self.__array_interface__["data"][0]):
            lease = None
        self._lease = lease

    def _check(self) -> None:
        lease = self._lease
        if lease is not None and lease.released:
            lease.check()

    @property
    def released(self) -> bool:
        """Whether the sample this view belongs to was released."""
        return self._lease is not None and self._lease.released

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(_plain(x) for x in inputs)
        if "out" in kwargs:
            kwargs["out"] = _plain(kwargs["out"])
        return getattr(ufunc, method)(*inputs, **kwargs)

    def __array_function__(self, func, types, args, kwargs):
        _check_args(args)
        _check_args(kwargs.values())
        return super().__array_function__(func, types, args, kwargs)

    def __getitem__(self, key):
        self._check()
        return super().__getitem__(key)

    def __setitem__(self, key, value):
        self._check()
        super().__setitem__(key, value)

    def __iter__(self):
        self._check()
        return super().__iter__()

    def __repr__(self):
        if self.released:
            return f"<SampleArray of a released sample, shape={self.shape}, dtype={self.dtype}>"
        return repr(self.view(np.ndarray)).replace("array(", "SampleArray(", 1)

    def __str__(self):
        self._check()
        return str(self.view(np.ndarray))

    def __bool__(self):
        self._check()
        return super().__bool__()

    def __int__(self):
        self._check()
        return super().__int__()

    def __float__(self):
        self._check()
        return super().__float__()

    def __array__(self, dtype=None, copy=None):
        self._check()
        base = self.view(np.ndarray)
        if dtype is not None and dtype != base.dtype:
            return base.astype(dtype)
        return base.copy() if copy else base

    def __reduce__(self):
        self._check()
        return self.view(np.ndarray).copy().__reduce__()

    def __copy__(self):
        return self.copy()

    def __deepcopy__(self, memo):
        return self.copy()

    def copy(self, order="C"):
        self._check()
        return np.array(self.view(np.ndarray), order=order, copy=True)

    def astype(self, dtype, *args, **kwargs):
        self._check()
        return self.view(np.ndarray).astype(dtype, *args, **kwargs)

    def tobytes(self, order="C"):
        self._check()
        return self.view(np.ndarray).tobytes(order)

    def tolist(self):
        self._check()
        return self.view(np.ndarray).tolist()

    def item(self, *args):
        self._check()
        return self.view(np.ndarray).item(*args)


class Sample:
    """A received sample: header fields as attributes, payload views while held.

    Use it as a context manager or call :meth:`release`; the iterator of a subscription
    releases each sample when it fetches the next.
    """

    __slots__ = (
        "header",
        "service",
        "lost_before",
        "after_restart",
        "publisher_id",
        "_lease",
        "_address",
        "_nbytes",
    )

    #: The header's ctypes class (set by the subclasses).
    HEADER = None

    def __init__(self, sample, header, service: str, address: int, nbytes: int):
        self.header = header
        self.service = service
        self.lost_before = 0
        self.after_restart = False
        self.publisher_id = 0
        self._address = address
        self._nbytes = nbytes
        self._lease = _Lease(sample, address, nbytes, service)

    def __getattr__(self, name):
        # Header fields (seq, host_ns, width, ...) as attributes.
        try:
            return getattr(object.__getattribute__(self, "header"), name)
        except AttributeError:
            raise AttributeError(
                f"{type(self).__name__!s} has no attribute {name!r}"
            ) from None

    def __dir__(self):
        return sorted(set(super().__dir__()) | {n for n, _ in self.HEADER._fields_})

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
        return False

    def __repr__(self):
        state = "released" if self.released else "held"
        return f"<{type(self).__name__} {self.service} seq={self.header.seq} ({state})>"

    @property
    def released(self) -> bool:
        """Whether :meth:`release` was called."""
        return self._lease is None

    def release(self) -> None:
        """Releases the sample (idempotent).

        Its shared-memory chunk goes back to the publisher at once, or, when numpy views of
        it are still referenced, as soon as the last of them is dropped; those views raise
        :class:`SampleReleasedError` on use meanwhile.
        """
        lease, self._lease = self._lease, None
        if lease is not None:
            lease.released = True

    def _held(self) -> _Lease:
        lease = self._lease
        if lease is None:
            raise SampleReleasedError(
                f"the sample {self.service} seq={self.header.seq} was released"
            )
        return lease

    @property
    def payload_address(self) -> int:
        """Address of the payload in this process's mapping of the shared memory."""
        self._held()
        return self._address

    @property
    def payload_nbytes(self) -> int:
        """Bytes of valid payload (as the header states, bounded by the shared slice)."""
        return self._nbytes

    def _view(self, dtype, shape, strides=None, offset: int = 0, nbytes: int | None = None):
        lease = self._held()
        dtype = np.dtype(dtype)
        n = self._nbytes if nbytes is None else nbytes
        if n == 0:
            arr = np.zeros(shape, dtype=dtype).view(SampleArray)
            arr._lease = lease
            arr.flags.writeable = False
            return arr
        root = (ctypes.c_uint8 * n).from_address(self._address)
        # The ctypes root keeps the lease alive for as long as any view of it exists.
        root._panoptes_lease = lease
        base = np.frombuffer(root, dtype=np.uint8)
        arr = np.ndarray(
            shape, dtype=dtype, buffer=base, offset=offset, strides=strides
        ).view(SampleArray)
        arr._lease = lease
        arr.flags.writeable = False
        return arr

    def bytes_view(self) -> SampleArray:
        """The valid payload as a 1-D ``uint8`` view."""
        return self._view(np.uint8, (self._nbytes,))


class Frame(Sample):
    """A frame of a ``frames`` service (:class:`panoptes.FrameHeader` fields as attributes)."""

    __slots__ = ()

    @property
    def pixel_format_name(self) -> str:
        return PixelFormat.name(self.header.pixel_format)

    @property
    def plane_count(self) -> int:
        """Planes (at least 1)."""
        return max(self.header.planes, 1)

    @property
    def data(self) -> SampleArray:
        """The image bytes (``payload_len``), 1-D ``uint8``."""
        return self.bytes_view()

    @property
    def array(self) -> SampleArray:
        """The image as a numpy view shaped by pixel format.

        gray8/gray16/f32/u16: (H, W); rgb8/bgr8: (H, W, 3); rgba8: (H, W, 4); yuyv: (H, W, 2);
        nv12: (H + ceil(H/2), W) (Y rows, then interleaved UV rows). With ``planes`` > 1 (event
        representations: a time surface or histogram has 2 [OFF, ON], a voxel grid one per bin;
        dewarp views) a leading plane axis: (planes, H, W[, C]). Compressed formats (mjpeg,
        h264), unknown codes and payloads shorter than the header's geometry: the bytes, 1-D
        ``uint8``. Rows honour ``stride`` (the view is not contiguous when rows are padded).
        """
        h = self.header
        self._held()
        width, height, stride = h.width, h.height, h.stride
        fmt = h.pixel_format
        planes = max(h.planes, 1)
        if fmt == PixelFormat.NV12:
            rows = height + (height + 1) // 2
            need = stride * rows * planes
            if need > self._nbytes or stride < width:
                return self.bytes_view()
            shape, strides = (rows, width), (stride, 1)
            if planes > 1:
                shape, strides = (planes,) + shape, (stride * rows,) + strides
            return self._view(np.uint8, shape, strides)
        packed = PixelFormat.PACKED.get(fmt)
        if packed is None:
            return self.bytes_view()
        dtype, channels = packed
        pixel = dtype.itemsize * max(channels, 1)
        need = stride * height * planes
        if stride < width * pixel or need > self._nbytes:
            return self.bytes_view()
        shape = (height, width)
        strides = (stride, pixel)
        if channels:
            shape, strides = shape + (channels,), strides + (dtype.itemsize,)
        if planes > 1:
            shape, strides = (planes,) + shape, (stride * height,) + strides
        return self._view(dtype, shape, strides)


class EventPacket(Sample):
    """A packet of an ``events`` service (:class:`panoptes.EventPacketHeader` fields)."""

    __slots__ = ()

    @property
    def events(self) -> SampleArray:
        """The ``count`` events: structured view with fields t <i8, x <u2, y <u2, p u1."""
        return self._view(EVENT_DTYPE, (self._nbytes // EVENT_DTYPE.itemsize,))

    def __len__(self) -> int:
        return self._nbytes // EVENT_DTYPE.itemsize


class ImuPacket(Sample):
    """A packet of an ``imu`` service."""

    __slots__ = ()

    @property
    def samples(self) -> SampleArray:
        """Fields t_us <i8, accel_g (3,) <f4, gyro_dps (3,) <f4, temperature_c <f4."""
        return self._view(IMU_DTYPE, (self._nbytes // IMU_DTYPE.itemsize,))

    def __len__(self) -> int:
        return self._nbytes // IMU_DTYPE.itemsize


class TriggerPacket(Sample):
    """A packet of a ``triggers`` service."""

    __slots__ = ()

    @property
    def triggers(self) -> SampleArray:
        """Fields t_us <i8, channel <u4, value <u4."""
        return self._view(TRIGGER_DTYPE, (self._nbytes // TRIGGER_DTYPE.itemsize,))

    def __len__(self) -> int:
        return self._nbytes // TRIGGER_DTYPE.itemsize


class RawPacket(Sample):
    """A packet of a ``raw`` service: the sensor's own words."""

    __slots__ = ()

    @property
    def format_name(self) -> str:
        return RawFormat.name(self.header.format)

    @property
    def data(self) -> SampleArray:
        """The ``len`` bytes, 1-D ``uint8``."""
        return self.bytes_view()

    @property
    def words(self) -> SampleArray:
        """The bytes as sensor words (u2 for EVT 3.0, u4 for EVT 2.0, u8 for EVT 2.1)."""
        dtype = RawFormat.WORDS.get(self.header.format, np.dtype(np.uint8))
        return self._view(dtype, (self._nbytes // dtype.itemsize,))
