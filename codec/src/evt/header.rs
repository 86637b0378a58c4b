//! The ASCII header of Prophesee RAW files: `% key value` lines.

use std::io::{Read, Write};

use crate::error::Unsupported;
use crate::{CodecError, Geometry};

/// Headers longer than this are treated as corrupt (real ones are a few hundred bytes).
pub(crate) const MAX_HEADER_BYTES: usize = 1 << 20;

/// The word format of a RAW file's event data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EvtFormat {
    /// EVT 2.0: 32-bit words, one event each.
    Evt2,
    /// EVT 2.1: 64-bit words with a 32-pixel valid mask.
    Evt21,
    /// EVT 2.1 with the two 32-bit halves of each word swapped (`endianness=legacy`, IMX636 EVKs).
    Evt21Legacy,
    /// EVT 3.0: 16-bit words, vectorised.
    Evt3,
}

impl EvtFormat {
    /// Bytes per word.
    #[must_use]
    pub const fn word_bytes(self) -> usize {
        match self {
            EvtFormat::Evt2 => 4,
            EvtFormat::Evt21 | EvtFormat::Evt21Legacy => 8,
            EvtFormat::Evt3 => 2,
        }
    }

    /// The value of the header's `evt` key.
    #[must_use]
    pub const fn evt_version(self) -> &'static str {
        match self {
            EvtFormat::Evt2 => "2.0",
            EvtFormat::Evt21 | EvtFormat::Evt21Legacy => "2.1",
            EvtFormat::Evt3 => "3.0",
        }
    }

    /// The name in the header's `format` key.
    #[must_use]
    pub const fn format_name(self) -> &'static str {
        match self {
            EvtFormat::Evt2 => "EVT2",
            EvtFormat::Evt21 | EvtFormat::Evt21Legacy => "EVT21",
            EvtFormat::Evt3 => "EVT3",
        }
    }
}

/// The header of a RAW file: every `% key value` line, in file order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RawHeader {
    entries: Vec<(String, String)>,
}

/// Prophesee system IDs (OpenEB `SystemId`) with a known sensor size.
const SYSTEM_ID_GEOMETRY: &[(u32, u32, u32)] = &[
    (0x1F, 1280, 720), // EVK2 Gen4.0
    (0x27, 1280, 720), // EVK2 Gen4.1
    (0x28, 640, 480),  // EVK3 Gen3.1 (EVT3)
    (0x29, 640, 480),  // EVK2 Gen3.1
    (0x30, 1280, 720), // EVK3 Gen4.1
    (0x31, 1280, 720), // EVK3/EVK4 IMX636
    (0x32, 1280, 720), // EVK2 IMX636
];

/// OpenEB's first system ID that is not a legacy-endianness EVT 2.1 system (`SYSTEM_EVK2_SAPHIR`).
const FIRST_NON_LEGACY_SYSTEM_ID: u32 = 0x37;

/// Result of scanning a possibly incomplete header.
pub(crate) enum Scan {
    /// The header and its length in bytes.
    Done(RawHeader, usize),
    /// More bytes are needed to know where the header ends.
    NeedMore,
}

impl RawHeader {
    /// A header declaring `format` and `geometry` (keys `evt`, `format`, `geometry`).
    #[must_use]
    pub fn new(format: EvtFormat, geometry: Geometry) -> RawHeader {
        let mut fmt = format!(
            "{};height={};width={}",
            format.format_name(),
            geometry.height,
            geometry.width
        );
        if format == EvtFormat::Evt21Legacy {
            fmt.push_str(";endianness=legacy");
        }
        let mut header = RawHeader::default();
        header.set("evt", format.evt_version());
        header.set("format", &fmt);
        header.set(
            "geometry",
            &format!("{}x{}", geometry.width, geometry.height),
        );
        header
    }

    /// Parses the header at the start of `bytes` (the whole file or at least its whole header).
    /// Returns the header and its length in bytes: the event words start there. The header ends
    /// after `% end\n` or before the first line that does not start with `% `.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when `bytes` ends inside a header line.
    pub fn parse(bytes: &[u8]) -> Result<(RawHeader, usize), CodecError> {
        match Self::scan(bytes, true)? {
            Scan::Done(h, n) => Ok((h, n)),
            Scan::NeedMore => Err(CodecError::Corrupt {
                offset: bytes.len() as u64,
                reason: "truncated RAW header".into(),
            }),
        }
    }

    /// Reads the header from a stream that cannot seek (a FIFO, a pipe, a socket): reads
    /// chunks until the header's end is known, and returns the header with the bytes read past
    /// it (the start of the event words).
    pub fn read_from<R: Read>(reader: &mut R) -> Result<(RawHeader, Vec<u8>), CodecError> {
        let mut bytes = Vec::new();
        let mut chunk = [0u8; 4096];
        loop {
            let n = reader.read(&mut chunk)?;
            bytes.extend_from_slice(&chunk[..n]);
            if let Scan::Done(header, len) = Self::scan(&bytes, n == 0)? {
                return Ok((header, bytes.split_off(len)));
            }
        }
    }

    /// Scans the header; with `eof` false, a header line cut by the end of `bytes` asks for more.
    pub(crate) fn scan(bytes: &[u8], eof: bool) -> Result<Scan, CodecError> {
        let mut header = RawHeader::default();
        let mut pos = 0usize;
        loop {
            let rest = &bytes[pos..];
            if rest.len() < 2 {
                // "%" alone might be the start of a line: wait for more unless at the end.
                if !eof && rest.first().is_none_or(|&b| b == b'%') {
                    return Ok(Scan::NeedMore);
                }
                return Ok(Scan::Done(header, pos));
            }
            if !rest.starts_with(b"% ") {
                return Ok(Scan::Done(header, pos));
            }
            let Some(nl) = rest.iter().position(|&b| b == b'\n') else {
                if pos + rest.len() > MAX_HEADER_BYTES {
                    return Err(CodecError::Corrupt {
                        offset: pos as u64,
                        reason: "RAW header line too long".into(),
                    });
                }
                return if eof {
                    Err(CodecError::Corrupt {
                        offset: bytes.len() as u64,
                        reason: "truncated RAW header".into(),
                    })
                } else {
                    Ok(Scan::NeedMore)
                };
            };
            let line = String::from_utf8_lossy(&rest[2..nl]);
            let line = line.trim_end_matches('\r').trim();
            pos += nl + 1;
            if pos > MAX_HEADER_BYTES {
                return Err(CodecError::Corrupt {
                    offset: pos as u64,
                    reason: "RAW header too long".into(),
                });
            }
            if line == "end" {
                return Ok(Scan::Done(header, pos));
            }
            let (key, value) = line.split_once(' ').unwrap_or((line, ""));
            if !key.is_empty() {
                header
                    .entries
                    .push((key.to_string(), value.trim().to_string()));
            }
        }
    }

    /// All `(key, value)` pairs in file order.
    #[must_use]
    pub fn entries(&self) -> &[(String, String)] {
        &self.entries
    }

    /// The value of the last line with `key`.
    #[must_use]
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries
            .iter()
            .rev()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Sets `key` (replacing its first occurrence, or appending).
    pub fn set(&mut self, key: &str, value: &str) {
        let value = value.replace(['\n', '\r'], " ");
        if let Some(e) = self.entries.iter_mut().find(|(k, _)| k == key) {
            e.1 = value;
        } else {
            self.entries.push((key.to_string(), value));
        }
    }

    /// The `format` key split into its name and `key=value` options.
    fn format_field(&self) -> Option<(String, Vec<(String, String)>)> {
        let f = self.get("format")?;
        let mut parts = f.split(';');
        let name = parts.next()?.trim().to_ascii_uppercase();
        let opts = parts
            .filter_map(|p| p.split_once('='))
            .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
            .collect();
        Some((name, opts))
    }

    fn system_id(&self) -> Option<u32> {
        let v = self.get("system_ID")?.trim();
        v.strip_prefix("0x")
            .map_or_else(|| v.parse().ok(), |h| u32::from_str_radix(h, 16).ok())
    }

    /// The word format, from the `format` key, else the `evt` key.
    ///
    /// # Errors
    /// [`CodecError::Unsupported`] for an unknown format or when neither key is present.
    pub fn format(&self) -> Result<EvtFormat, CodecError> {
        let (name, opts) = match self.format_field() {
            Some((name, opts)) => (name, opts),
            None => {
                let evt = self
                    .get("evt")
                    .ok_or(CodecError::Unsupported(Unsupported::RawNoFormat))?;
                let name = match evt.trim() {
                    "2.0" | "2" => "EVT2",
                    "2.1" => "EVT21",
                    "3.0" | "3" => "EVT3",
                    other => {
                        return Err(Unsupported::RawEvt {
                            evt: other.to_owned(),
                        }
                        .into());
                    }
                };
                (name.to_string(), Vec::new())
            }
        };
        match name.as_str() {
            "EVT2" | "EVT20" => Ok(EvtFormat::Evt2),
            "EVT3" | "EVT30" => Ok(EvtFormat::Evt3),
            "EVT21" => {
                let endianness = opts
                    .iter()
                    .find(|(k, _)| k == "endianness")
                    .map(|(_, v)| v.as_str())
                    .or_else(|| self.get("endianness"));
                let legacy = match endianness {
                    Some(e) => e.eq_ignore_ascii_case("legacy"),
                    None => self
                        .system_id()
                        .is_some_and(|id| id != 0 && id < FIRST_NON_LEGACY_SYSTEM_ID),
                };
                Ok(if legacy {
                    EvtFormat::Evt21Legacy
                } else {
                    EvtFormat::Evt21
                })
            }
            other => Err(Unsupported::RawFormat {
                format: other.to_owned(),
            }
            .into()),
        }
    }

    /// The sensor size: `geometry` key, else the `format` options, else inferred from
    /// `plugin_name`, `sensor_generation` or `system_ID`.
    #[must_use]
    pub fn geometry(&self) -> Option<Geometry> {
        if let Some((w, h)) = self.get("geometry").and_then(|g| g.split_once('x'))
            && let (Ok(width), Ok(height)) = (w.trim().parse(), h.trim().parse())
        {
            return Some(Geometry { width, height });
        }
        if let Some((_, opts)) = self.format_field() {
            let get = |key: &str| {
                opts.iter()
                    .find(|(k, _)| k == key)
                    .and_then(|(_, v)| v.parse::<u32>().ok())
            };
            if let (Some(width), Some(height)) = (get("width"), get("height")) {
                return Some(Geometry { width, height });
            }
        }
        let hd = Geometry {
            width: 1280,
            height: 720,
        };
        let vga = Geometry {
            width: 640,
            height: 480,
        };
        if let Some(plugin) = self.get("plugin_name") {
            let p = plugin.to_ascii_lowercase();
            if ["imx636", "imx637", "imx646", "gen4", "gen41", "evk4"]
                .iter()
                .any(|s| p.contains(s))
            {
                return Some(hd);
            }
            if p.contains("gen3") || p.contains("gen31") {
                return Some(vga);
            }
        }
        if let Some(gen_) = self.get("sensor_generation") {
            let g = gen_.trim();
            if g.starts_with('4') {
                return Some(hd);
            }
            if g.starts_with('3') {
                return Some(vga);
            }
        }
        let id = self.system_id()?;
        SYSTEM_ID_GEOMETRY
            .iter()
            .find(|(i, _, _)| *i == id)
            .map(|&(_, width, height)| Geometry { width, height })
    }

    /// Writes the header lines, always ending with `% end`.
    ///
    /// # Errors
    /// [`CodecError::Io`] when writing fails.
    pub fn write<W: Write>(&self, w: &mut W) -> Result<(), CodecError> {
        let mut text = String::new();
        for (k, v) in &self.entries {
            if k == "end" {
                continue;
            }
            text.push_str("% ");
            text.push_str(k);
            if !v.is_empty() {
                text.push(' ');
                text.push_str(v);
            }
            text.push('\n');
        }
        text.push_str("% end\n");
        w.write_all(text.as_bytes())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_faery_header_without_end() {
        let bytes =
            b"% evt 3.0\n% format EVT3;width=1280;height=720\n% geometry 1280x720\n\x00\x80";
        let (h, n) = RawHeader::parse(bytes).expect("parse");
        assert_eq!(n, bytes.len() - 2);
        assert_eq!(h.format().expect("format"), EvtFormat::Evt3);
        assert_eq!(
            h.geometry(),
            Some(Geometry {
                width: 1280,
                height: 720
            })
        );
        assert_eq!(h.entries().len(), 3);
    }

    #[test]
    fn reads_from_a_stream_in_small_pieces() {
        /// Hands out at most 3 bytes per read, like a slow pipe.
        struct Trickle<'a>(&'a [u8]);
        impl Read for Trickle<'_> {
            fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
                let n = out.len().min(3).min(self.0.len());
                out[..n].copy_from_slice(&self.0[..n]);
                self.0 = &self.0[n..];
                Ok(n)
            }
        }
        let bytes = b"% evt 2.0\n% format EVT2;width=64;height=32\n% end\nWORDS";
        let (h, rest) = RawHeader::read_from(&mut Trickle(bytes)).expect("header");
        assert_eq!(h.format().expect("format"), EvtFormat::Evt2);
        assert!(b"WORDS".starts_with(&rest), "{rest:?}");
        let (h, rest) = RawHeader::read_from(&mut Trickle(b"% evt 3.0\n")).expect("eof header");
        assert_eq!((h.entries().len(), rest.len()), (1, 0));
    }

    #[test]
    fn parses_end_and_infers() {
        let bytes =
            b"% date 2023-01-01 10:00:00\n% plugin_name hal_plugin_gen3_fx3\n% evt 2.0\n% end\n% x";
        let (h, n) = RawHeader::parse(bytes).expect("parse");
        assert_eq!(&bytes[n..], b"% x");
        assert_eq!(h.get("date"), Some("2023-01-01 10:00:00"));
        assert_eq!(h.format().expect("format"), EvtFormat::Evt2);
        assert_eq!(
            h.geometry(),
            Some(Geometry {
                width: 640,
                height: 480
            })
        );
        let legacy = b"% format EVT21;height=720;width=1280;endianness=legacy\n% end\n";
        let (h, _) = RawHeader::parse(legacy).expect("parse");
        assert_eq!(h.format().expect("format"), EvtFormat::Evt21Legacy);
        let by_id = b"% evt 2.1\n% system_ID 49\n% end\n";
        let (h, _) = RawHeader::parse(by_id).expect("parse");
        assert_eq!(h.format().expect("format"), EvtFormat::Evt21Legacy);
        assert_eq!(h.geometry().map(|g| g.width), Some(1280));
    }

    #[test]
    fn write_round_trips() {
        let h = RawHeader::new(
            EvtFormat::Evt21Legacy,
            Geometry {
                width: 320,
                height: 240,
            },
        );
        let mut bytes = Vec::new();
        h.write(&mut bytes).expect("write");
        assert!(bytes.ends_with(b"% end\n"));
        let (back, n) = RawHeader::parse(&bytes).expect("parse");
        assert_eq!(n, bytes.len());
        assert_eq!(back, h);
        assert_eq!(back.format().expect("format"), EvtFormat::Evt21Legacy);
    }

    #[test]
    fn truncated_header_is_an_error() {
        assert!(RawHeader::parse(b"% evt 3.0\n% format EVT3").is_err());
        assert!(matches!(
            RawHeader::scan(b"% evt 3.0\n%", false),
            Ok(Scan::NeedMore)
        ));
        let (h, n) = RawHeader::parse(b"").expect("empty");
        assert_eq!((h.entries().len(), n), (0, 0));
    }
}
