//! The exact summary of an event stream, as `panoptes events info` prints it and as the
//! fixtures' `expected.json` (computed with faery and dv-processing) state it.

use panoptes_proto::Event;

/// Count, first and last timestamp, sum of (t - t_first), sums of x and y and the ON count.
/// Integer sums are exact (i128/u128 cannot overflow for any realistic file).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Summary {
    /// Number of events.
    pub count: u64,
    /// Timestamp of the first event, microseconds.
    pub t_first: Option<i64>,
    /// Timestamp of the last event, microseconds.
    pub t_last: Option<i64>,
    /// Sum over all events of (t - t_first).
    pub sum_dt: i128,
    /// Sum of x.
    pub sum_x: u128,
    /// Sum of y.
    pub sum_y: u128,
    /// Events with p = 1.
    pub on_count: u64,
}

impl Summary {
    /// Adds events (in file order) to the summary.
    pub fn add(&mut self, events: &[Event]) {
        let Some(first) = events.first() else {
            return;
        };
        let t0 = *self.t_first.get_or_insert(first.t);
        let mut sum_dt = 0i128;
        let (mut sx, mut sy, mut on) = (0u64, 0u64, 0u64);
        // Chunk so the u64 partial sums cannot overflow (65536 * 65535 < 2^32).
        for chunk in events.chunks(65_536) {
            let (mut cx, mut cy) = (0u64, 0u64);
            for e in chunk {
                sum_dt += i128::from(e.t - t0);
                cx += u64::from(e.x);
                cy += u64::from(e.y);
                on += u64::from(e.p != 0);
            }
            sx += cx;
            sy += cy;
        }
        self.count += events.len() as u64;
        self.t_last = events.last().map(|e| e.t);
        self.sum_dt += sum_dt;
        self.sum_x += u128::from(sx);
        self.sum_y += u128::from(sy);
        self.on_count += on;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_are_exact_and_incremental() {
        let ev: Vec<Event> = (0..1000)
            .map(|i| Event::new(100 + i, (i % 7) as u16, (i % 5) as u16, (i % 2) as u8))
            .collect();
        let mut whole = Summary::default();
        whole.add(&ev);
        let mut parts = Summary::default();
        for c in ev.chunks(33) {
            parts.add(c);
        }
        assert_eq!(whole, parts);
        assert_eq!(whole.count, 1000);
        assert_eq!(whole.t_first, Some(100));
        assert_eq!(whole.t_last, Some(1099));
        assert_eq!(whole.sum_dt, (0..1000).sum::<i128>());
        assert_eq!(whole.on_count, 500);
    }
}
