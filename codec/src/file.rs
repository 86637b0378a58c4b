//! Opening and creating event files by name: the format follows the extension (`.raw`,
//! `.aedat4`, `.dat`, `.csv`, `.npy`), checked against the file's first bytes where the format
//! has a signature.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::aedat::{Aedat4Reader, Aedat4Writer, StreamKind};
use crate::dat::{DatReader, DatWriter};
use crate::error::Unsupported;
use crate::evt::{EvtFormat, RawReader, RawWriter};
use crate::text::{CsvReader, CsvWriter, NpyReader, NpyWriter};
use crate::{CodecError, EventReader, EventWriter, Geometry};

/// Word format of a Prophesee RAW output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputFormat {
    /// EVT 2.0.
    Evt2,
    /// EVT 2.1.
    Evt21,
    /// EVT 3.0.
    Evt3,
}

/// An opened event file.
pub struct Opened {
    /// Its events.
    pub reader: Box<dyn EventReader + Send>,
    /// `"evt3"`, `"evt2"`, `"evt21"`, `"aedat4"`, `"dat"`, `"csv"` or `"npy"` (or the name a
    /// reader of another crate gives, [`Opened::new`]).
    pub format: &'static str,
    /// The file's size in bytes.
    pub file_len: u64,
    bytes_read: Arc<AtomicU64>,
}

impl core::fmt::Debug for Opened {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Opened")
            .field("format", &self.format)
            .field("file_len", &self.file_len)
            .finish_non_exhaustive()
    }
}

impl Opened {
    /// An event file opened by a reader of another crate (`panoptes-ros2`'s MCAP reader);
    /// [`Opened::bytes_read`] stays 0.
    #[must_use]
    pub fn new(reader: Box<dyn EventReader + Send>, format: &'static str, file_len: u64) -> Opened {
        Opened {
            reader,
            format,
            file_len,
            bytes_read: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Bytes read from the file so far (for progress output).
    #[must_use]
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }
}

/// A reader that counts what passes through it.
struct Counting<R> {
    inner: R,
    n: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.n.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

const IO_BUFFER: usize = 1 << 20;

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

fn unsupported(path: &Path) -> CodecError {
    CodecError::Unsupported(Unsupported::FileExtension {
        path: path.to_path_buf(),
    })
}

/// Opens `path` for reading, streaming with bounded memory.
///
/// # Errors
/// The file cannot be opened, its extension is unknown, or its header is invalid.
pub fn open(path: &Path) -> Result<Opened, CodecError> {
    let file = File::open(path)?;
    let file_len = file.metadata()?.len();
    let bytes_read = Arc::new(AtomicU64::new(0));
    let input = BufReader::with_capacity(
        IO_BUFFER,
        Counting {
            inner: file,
            n: Arc::clone(&bytes_read),
        },
    );
    let (reader, format): (Box<dyn EventReader + Send>, &'static str) =
        match extension(path).as_str() {
            "raw" => {
                let r = RawReader::new(input)?;
                let name = match r.format() {
                    EvtFormat::Evt2 => "evt2",
                    EvtFormat::Evt21 | EvtFormat::Evt21Legacy => "evt21",
                    EvtFormat::Evt3 => "evt3",
                };
                (Box::new(r), name)
            }
            "aedat4" => (Box::new(Aedat4Reader::new(input)?), "aedat4"),
            "dat" => (Box::new(DatReader::new(input)?), "dat"),
            "csv" => (Box::new(CsvReader::new(input)?), "csv"),
            "npy" => (Box::new(NpyReader::new(input)?), "npy"),
            _ => return Err(unsupported(path)),
        };
    Ok(Opened {
        reader,
        format,
        file_len,
        bytes_read,
    })
}

/// Creates `path` for writing events of a `geometry` sensor; `raw` picks the word format of a
/// `.raw` file.
///
/// # Errors
/// The file cannot be created, or its extension is unknown.
pub fn create(
    path: &Path,
    raw: OutputFormat,
    geometry: Geometry,
) -> Result<Box<dyn EventWriter>, CodecError> {
    let ext = extension(path);
    if !matches!(ext.as_str(), "raw" | "aedat4" | "dat" | "csv" | "npy") {
        return Err(unsupported(path));
    }
    let out = BufWriter::with_capacity(IO_BUFFER, File::create(path)?);
    Ok(match ext.as_str() {
        "raw" => {
            let f = match raw {
                OutputFormat::Evt2 => EvtFormat::Evt2,
                OutputFormat::Evt21 => EvtFormat::Evt21,
                OutputFormat::Evt3 => EvtFormat::Evt3,
            };
            Box::new(RawWriter::new(out, f, geometry)?)
        }
        "aedat4" => Box::new(Aedat4Writer::new(out, geometry, &[StreamKind::Events])?),
        "dat" => Box::new(DatWriter::new(out, Some(geometry))?),
        "csv" => Box::new(CsvWriter::new(out, Some(geometry))?),
        _ => Box::new(NpyWriter::new(out)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_are_typed_and_keep_their_text_and_source() {
        let path = Path::new("/nonexistent-dir/events.foo");
        let Err(err) = create(
            path,
            OutputFormat::Evt3,
            Geometry {
                width: 4,
                height: 4,
            },
        ) else {
            panic!("an unknown extension is refused");
        };
        assert!(
            matches!(&err, CodecError::Unsupported(Unsupported::FileExtension { path: p }) if p == path),
            "{err:?}"
        );
        assert_eq!(
            err.to_string(),
            "unsupported: /nonexistent-dir/events.foo: unknown event file extension (use .raw, .aedat4, .dat, .csv or .npy)"
        );
        let Err(err) = open(Path::new("/nonexistent-dir/events.raw")) else {
            panic!("a missing file is refused");
        };
        let source = std::error::Error::source(&err).expect("the i/o error is the source");
        assert!(
            source.downcast_ref::<std::io::Error>().is_some(),
            "{source:?}"
        );
    }
}
