//! Events seen as two 8-byte words, for decoders that write many of them.

use panoptes_proto::Event;

/// The second 8 bytes of an [`Event`] (x, y, p, zero padding) as one integer, in memory order.
#[inline(always)]
pub(crate) fn upper(x: u16, y: u16, p: u8) -> u64 {
    let [x0, x1] = x.to_ne_bytes();
    let [y0, y1] = y.to_ne_bytes();
    u64::from_ne_bytes([x0, x1, y0, y1, p, 0, 0, 0])
}

// The layout `as_pairs` and `upper` rely on (also checked in panoptes-proto's layout tests).
const _: () = {
    assert!(std::mem::size_of::<Event>() == 16);
    assert!(std::mem::align_of::<Event>() == 8);
    assert!(std::mem::offset_of!(Event, t) == 0);
    assert!(std::mem::offset_of!(Event, x) == 8);
    assert!(std::mem::offset_of!(Event, y) == 10);
    assert!(std::mem::offset_of!(Event, p) == 12);
    assert!(std::mem::offset_of!(Event, pad) == 13);
};

/// `out` seen as pairs of 8-byte words (t; x, y, p, padding), so that an event is written with
/// two 8-byte stores (or one 16-byte store) instead of one store per field.
#[allow(unsafe_code)]
#[inline(always)]
pub(crate) fn as_pairs(out: &mut [Event]) -> &mut [[u64; 2]] {
    // SAFETY: `Event` is `#[repr(C)]`, 16 bytes, 8-aligned, with `t` in the first 8 bytes and
    // x, y, p, pad in the next 8 (asserted above at compile time), so `[u64; 2]` has the same
    // size and alignment and the same `len` covers the same bytes. Every bit pattern is a valid
    // `Event` and a valid `[u64; 2]` (integers and bytes only, no padding the compiler owns),
    // and the returned slice borrows `out` mutably for its whole life, so nothing aliases it.
    unsafe { std::slice::from_raw_parts_mut(out.as_mut_ptr().cast::<[u64; 2]>(), out.len()) }
}
