//! The emulated USB cable: lets a test or a configuration unplug and replug an emulated device.
//!
//! An emulator holds an `Arc<Cable>` and the cable [`generation`](Cable::generation) it was
//! plugged in at. While the cable is unplugged, and forever after it was unplugged once (the
//! handle is stale, as a libusb handle is after a real unplug), every transfer of that emulator
//! fails with `TransferError::NoDevice`. A driver recovers the way it would from hardware: it
//! opens the device again, which gives a fresh emulator on the same cable once it is plugged.
//!
//! Unplugging is either commanded ([`unplug`](Cable::unplug) / [`replug`](Cable::replug)) or
//! scheduled ([`Cable::scheduled`]: unplugged for the last `down` of every `period`, computed from
//! the clock, so no thread is needed).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A cable between the host and one emulated device.
#[derive(Debug)]
pub struct Cable {
    start: Instant,
    schedule: Option<(Duration, Duration)>,
    manual_unplugged: AtomicBool,
    manual_unplugs: AtomicU64,
}

impl Default for Cable {
    fn default() -> Self {
        Self::new()
    }
}

impl Cable {
    /// A plugged cable that only unplugs on command.
    #[must_use]
    pub fn new() -> Cable {
        Cable {
            start: Instant::now(),
            schedule: None,
            manual_unplugged: AtomicBool::new(false),
            manual_unplugs: AtomicU64::new(0),
        }
    }

    /// A cable unplugged during the last `down` of every `period` from now (`down` is clamped
    /// below `period`), plus any commanded unplugs.
    #[must_use]
    pub fn scheduled(period: Duration, down: Duration) -> Cable {
        let period = period.max(Duration::from_millis(1));
        let down = down.min(period / 2);
        Cable {
            schedule: Some((period, down)),
            ..Cable::new()
        }
    }

    /// Unplugs the device (commanded).
    pub fn unplug(&self) {
        if !self.manual_unplugged.swap(true, Ordering::AcqRel) {
            self.manual_unplugs.fetch_add(1, Ordering::AcqRel);
        }
    }

    /// Plugs the device back in (commanded).
    pub fn replug(&self) {
        self.manual_unplugged.store(false, Ordering::Release);
    }

    fn scheduled_state(&self) -> (u64, bool) {
        let Some((period, down)) = self.schedule else {
            return (0, true);
        };
        let t = self.start.elapsed().as_nanos();
        let (p, d) = (period.as_nanos(), down.as_nanos());
        let unplugs = ((t + d) / p) as u64;
        (unplugs, t % p < p - d)
    }

    /// Unplugs so far (commanded and scheduled); a device plugged at generation `g` is stale
    /// once this exceeds `g`.
    #[must_use]
    pub fn generation(&self) -> u64 {
        self.manual_unplugs.load(Ordering::Acquire) + self.scheduled_state().0
    }

    /// Whether the device is plugged in now.
    #[must_use]
    pub fn plugged(&self) -> bool {
        !self.manual_unplugged.load(Ordering::Acquire) && self.scheduled_state().1
    }

    /// Whether a device plugged in at `generation` can still talk.
    #[must_use]
    pub fn connected(&self, generation: u64) -> bool {
        self.plugged() && self.generation() == generation
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commanded_unplug_makes_old_handles_stale() {
        let c = Cable::new();
        let g = c.generation();
        assert!(c.connected(g));
        c.unplug();
        assert!(!c.plugged() && !c.connected(g));
        c.replug();
        assert!(c.plugged());
        assert!(!c.connected(g), "the old handle stays dead");
        assert!(c.connected(c.generation()));
    }

    #[test]
    fn scheduled_unplugs_follow_the_clock() {
        let c = Cable::scheduled(Duration::from_millis(20), Duration::from_millis(5));
        let mut seen_down = false;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_millis(70) {
            seen_down |= !c.plugged();
        }
        assert!(seen_down);
        assert!(c.generation() >= 3, "{}", c.generation());
    }
}
