//! Checks shared by the fuzz targets.

use std::io::Read;

use panoptes_codec::evt::{StreamDecoder, WordFormat};
use panoptes_codec::{Event, EventReader, Geometry};

/// Most events a target decodes before it stops (keeps every input fast).
pub const MAX_EVENTS: usize = 1 << 22;

/// The geometry a stream target decodes with, chosen by the input's first byte.
pub fn geometry_of(data: &[u8]) -> Option<Geometry> {
    match data.first().map(|b| b & 3) {
        Some(1) => Some(Geometry {
            width: 1280,
            height: 720,
        }),
        Some(2) => Some(Geometry {
            width: 7,
            height: 3,
        }),
        _ => None,
    }
}

/// `count` then `decode` of `bytes`: count must not change the state and must equal what
/// decode writes; a slice one event short must fail and leave the decoder unchanged.
fn decode_exact<F: WordFormat>(d: &mut StreamDecoder<F>, bytes: &[u8]) -> Vec<Event> {
    let c = d.count(bytes);
    assert_eq!(c, d.count(bytes), "count changed the state");
    if c > 0 {
        let mut short = vec![Event::default(); c - 1];
        let pending = d.pending_bytes();
        let offset = d.offset();
        assert!(
            d.decode(bytes, &mut short).is_err(),
            "decode into a short slice succeeded"
        );
        assert_eq!((d.pending_bytes(), d.offset()), (pending, offset));
        assert_eq!(d.count(bytes), c, "a failed decode changed the state");
    }
    let mut out = vec![Event::default(); c];
    let n = d
        .decode(bytes, &mut out)
        .expect("decode into a slice of count() events");
    assert_eq!(n, c, "count() != events decode() wrote");
    out
}

/// One-shot decode of `data` versus the same bytes split at a point the input chooses (its
/// first two bytes): same events, triggers, drops and final state.
pub fn check_stream<F: WordFormat>(data: &[u8]) {
    let geometry = geometry_of(data);
    let split = match data {
        [a, b, ..] => usize::from(u16::from_le_bytes([*a, *b])) % (data.len() + 1),
        _ => 0,
    };

    let mut one = StreamDecoder::<F>::new(geometry);
    let all = decode_exact(&mut one, data);

    let mut two = StreamDecoder::<F>::new(geometry);
    let (a, b) = data.split_at(split);
    let mut parts = decode_exact(&mut two, a);
    parts.extend(decode_exact(&mut two, b));
    // An empty call is a no-op.
    assert!(decode_exact(&mut two, &[]).is_empty());

    assert_eq!(
        all, parts,
        "split decode != one-shot decode (split at {split})"
    );
    let (mut t1, mut t2) = (Vec::new(), Vec::new());
    one.take_triggers(&mut t1);
    two.take_triggers(&mut t2);
    assert_eq!(t1, t2, "triggers differ");
    assert_eq!(one.dropped(), two.dropped());
    assert_eq!(one.offset(), data.len() as u64);
    assert_eq!(two.offset(), data.len() as u64);
    assert_eq!(one.pending_bytes(), data.len() % F::WORD);
    assert_eq!(two.pending_bytes(), one.pending_bytes());
    assert_eq!(one.finish().is_ok(), data.len() % F::WORD == 0);
    assert_eq!(two.finish().is_ok(), one.finish().is_ok());
    if let Some(g) = geometry {
        for e in &all {
            assert!(
                u32::from(e.x) < g.width && u32::from(e.y) < g.height,
                "{e:?} outside {g:?}"
            );
        }
    }
}

/// A reader that returns at most `step` bytes per call (short reads are legal for `Read`).
#[derive(Debug)]
pub struct Trickle<'a> {
    data: &'a [u8],
    step: usize,
}

impl<'a> Trickle<'a> {
    /// Reads `data` `step` bytes (at least 1) at a time.
    pub fn new(data: &'a [u8], step: usize) -> Self {
        Trickle {
            data,
            step: step.max(1),
        }
    }
}

impl Read for Trickle<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = buf.len().min(self.step).min(self.data.len());
        buf[..n].copy_from_slice(&self.data[..n]);
        self.data = &self.data[n..];
        Ok(n)
    }
}

/// How a reader run ended.
#[derive(Debug, PartialEq, Eq)]
pub enum End {
    /// `read` returned 0.
    Clean,
    /// `read` returned an error.
    Error,
    /// [`MAX_EVENTS`] reached.
    Limit,
}

/// Drains `reader` with `read(out, max)` calls: each returns at most `max` and appends exactly
/// what it returns.
pub fn drain(reader: &mut dyn EventReader, max: usize) -> (Vec<Event>, End) {
    let max = max.max(1);
    let mut out = Vec::new();
    loop {
        if out.len() >= MAX_EVENTS {
            return (out, End::Limit);
        }
        let before = out.len();
        match reader.read(&mut out, max) {
            Ok(0) => {
                assert_eq!(out.len(), before, "read returned 0 but appended events");
                return (out, End::Clean);
            }
            Ok(n) => {
                assert!(n <= max, "read returned {n} > max {max}");
                assert_eq!(out.len() - before, n, "read's return != events appended");
            }
            Err(_) => return (out, End::Error),
        }
    }
}

/// Drains two readers of the same input (one fed whole, one by short reads, different `max`)
/// and checks they end the same way, with the same events when they end cleanly.
pub fn check_readers(
    whole: &mut dyn EventReader,
    trickled: &mut dyn EventReader,
    max_a: usize,
    max_b: usize,
) {
    assert_eq!(whole.geometry(), trickled.geometry());
    let (a, end_a) = drain(whole, max_a);
    let (b, end_b) = drain(trickled, max_b);
    if end_a == End::Limit || end_b == End::Limit {
        return;
    }
    assert_eq!(end_a, end_b, "whole and short reads end differently");
    if end_a == End::Clean {
        assert_eq!(a, b, "events differ between whole and short reads");
    }
}
