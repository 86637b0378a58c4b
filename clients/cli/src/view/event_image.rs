//! Events rendered as a `mono8` image for the live view, as `panoptes snapshot` renders them:
//! grey (128) where nothing happened, white where the last event of the window was ON, black
//! where it was OFF. One image per window of the chosen rate, drawn into a reused buffer.
//!
//! ```
//! use panoptes_cli::view::event_image::EventImage;
//! use panoptes_proto::Event;
//! let mut img = EventImage::default();
//! img.add(4, 2, &[Event { t: 0, x: 1, y: 1, p: 1, ..Default::default() }]);
//! assert_eq!(img.pixels(), &[128, 128, 128, 128, 128, 255, 128, 128]);
//! img.clear();
//! assert!(img.pixels().iter().all(|&p| p == 128));
//! ```

use panoptes_proto::Event;

/// Grey of a pixel without events.
pub const BACKGROUND: u8 = 128;

/// The accumulating image.
#[derive(Debug, Default)]
pub struct EventImage {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
    events: u64,
}

impl EventImage {
    /// Draws `events` of a `width` x `height` sensor (a size change starts a new image);
    /// events outside the sensor are ignored.
    pub fn add(&mut self, width: u32, height: u32, events: &[Event]) {
        let (w, h) = (width as usize, height as usize);
        if (w, h) != (self.width, self.height) || self.pixels.len() != w * h {
            self.width = w;
            self.height = h;
            self.pixels.clear();
            self.pixels.resize(w * h, BACKGROUND);
        }
        for e in events {
            let (x, y) = (usize::from(e.x), usize::from(e.y));
            if x < w && y < h {
                self.pixels[y * w + x] = if e.p != 0 { 255 } else { 0 };
            }
        }
        self.events += events.len() as u64;
    }

    /// `(width, height)` of the image.
    #[must_use]
    pub fn size(&self) -> (u32, u32) {
        (
            u32::try_from(self.width).unwrap_or(0),
            u32::try_from(self.height).unwrap_or(0),
        )
    }

    /// The pixels, `width * height` bytes, row-major.
    #[must_use]
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// Events drawn since the last [`EventImage::clear`].
    #[must_use]
    pub fn events(&self) -> u64 {
        self.events
    }

    /// Starts the next window (back to the background).
    pub fn clear(&mut self) {
        self.pixels.fill(BACKGROUND);
        self.events = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(x: u16, y: u16, p: u8) -> Event {
        Event {
            t: 0,
            x,
            y,
            p,
            ..Default::default()
        }
    }

    #[test]
    fn last_event_wins_and_outside_events_are_ignored() {
        let mut img = EventImage::default();
        img.add(
            3,
            2,
            &[
                ev(0, 0, 1),
                ev(0, 0, 0),
                ev(2, 1, 1),
                ev(3, 0, 1),
                ev(0, 2, 0),
            ],
        );
        assert_eq!(img.pixels(), &[0, 128, 128, 128, 128, 255]);
        assert_eq!(img.events(), 5);
        assert_eq!(img.size(), (3, 2));
        img.add(2, 1, &[ev(1, 0, 1)]);
        assert_eq!(img.pixels(), &[128, 255]);
    }
}
