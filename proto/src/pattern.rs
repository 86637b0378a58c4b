//! The deterministic test pattern: payload content as a known function of the sequence number,
//! so tests can check every byte end to end (publisher -> shared memory -> subscriber).
//!
//! ```
//! use panoptes_proto::pattern;
//! let mut buf = vec![0u8; 64];
//! pattern::fill_frame(7, &mut buf);
//! assert_eq!(pattern::check_frame(7, &buf), None);
//! assert_eq!(pattern::check_frame(8, &buf), Some(0));
//! ```

use crate::Event;

/// Byte `i` of frame `seq`.
#[inline]
#[must_use]
pub fn frame_byte(seq: u64, i: u64) -> u8 {
    // Varies with both the position and the frame so that a stale or shifted buffer fails.
    (seq.wrapping_mul(31) ^ i ^ (i >> 8).wrapping_mul(7)) as u8
}

/// Fills `buf` with frame `seq`'s pattern.
pub fn fill_frame(seq: u64, buf: &mut [u8]) {
    for (i, b) in buf.iter_mut().enumerate() {
        *b = frame_byte(seq, i as u64);
    }
}

/// The first index where `buf` differs from frame `seq`'s pattern, `None` when it matches.
#[must_use]
pub fn check_frame(seq: u64, buf: &[u8]) -> Option<usize> {
    buf.iter()
        .enumerate()
        .position(|(i, &b)| b != frame_byte(seq, i as u64))
}

/// Number of events in packet `seq` for a nominal `per_packet` count (varies by up to +-50 %,
/// never 0).
#[must_use]
pub fn packet_event_count(seq: u64, per_packet: u64) -> u64 {
    let per_packet = per_packet.max(1);
    let spread = per_packet / 2;
    if spread == 0 {
        return per_packet;
    }
    (per_packet - spread / 2 + (seq.wrapping_mul(2_654_435_761) % spread)).max(1)
}

/// Event `k` of packet `seq`, for a sensor of `width` x `height` and packets `period_us` long.
#[inline]
#[must_use]
pub fn event(seq: u64, k: u64, period_us: u64, count: u64, width: u16, height: u16) -> Event {
    let t0 = (seq * period_us) as i64;
    // Spread the packet's events evenly over its period, monotonic within the packet.
    let dt = (k * period_us).checked_div(count).unwrap_or(0) as i64;
    let w = u64::from(width.max(1));
    let h = u64::from(height.max(1));
    Event::new(
        t0 + dt,
        ((seq.wrapping_mul(17) + k * 7) % w) as u16,
        ((seq.wrapping_mul(5) + k * 3) % h) as u16,
        ((seq + k) & 1) as u8,
    )
}

/// The first index where `events` differ from packet `seq`'s pattern, `None` when it matches.
#[must_use]
pub fn check_events(
    seq: u64,
    events: &[Event],
    period_us: u64,
    width: u16,
    height: u16,
) -> Option<usize> {
    let count = events.len() as u64;
    events
        .iter()
        .enumerate()
        .position(|(k, e)| *e != event(seq, k as u64, period_us, count, width, height))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_differ_between_sequence_numbers() {
        let mut a = vec![0; 4096];
        let mut b = vec![0; 4096];
        fill_frame(1, &mut a);
        fill_frame(2, &mut b);
        assert_ne!(a, b);
        assert_eq!(check_frame(1, &a), None);
        assert!(check_frame(2, &a).is_some());
    }

    #[test]
    fn events_are_monotonic_and_in_bounds() {
        for seq in 0..50 {
            let n = packet_event_count(seq, 1000);
            assert!((500..=1500).contains(&n), "{n}");
            let ev: Vec<Event> = (0..n).map(|k| event(seq, k, 1000, n, 346, 260)).collect();
            assert!(ev.windows(2).all(|w| w[0].t <= w[1].t));
            assert!(ev.iter().all(|e| e.x < 346 && e.y < 260 && e.p <= 1));
            assert!(
                ev[0].t >= (seq * 1000) as i64 && ev[n as usize - 1].t < ((seq + 1) * 1000) as i64
            );
            assert_eq!(check_events(seq, &ev, 1000, 346, 260), None);
            assert!(check_events(seq + 1, &ev, 1000, 346, 260).is_some());
        }
    }
}
