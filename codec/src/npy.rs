//! numpy `.npy`, the one copy of the project: the header (format 1.0 to 3.0, its Python dict
//! literal), C-order arrays of a few numeric dtypes (`panoptes events render`, `panoptes optics`,
//! `panoptes bev --map-out`, and every test reading them), and the pieces the event file
//! reader and writer of [`crate::text`] (the structured dtype `t, x, y, p`) are made of.
//!
//! ```
//! use panoptes_codec::npy::{NpyData, decode_f64, encode};
//! let bytes = encode(&[2, 3], &NpyData::F32(vec![0.0, 1.0, 2.0, 3.0, 4.0, f32::NAN])).unwrap();
//! let (shape, values) = decode_f64(&bytes).unwrap();
//! assert_eq!(shape, vec![2, 3]);
//! assert_eq!(values[4], 4.0);
//! assert!(values[5].is_nan());
//! ```

use std::io::Read;
use std::path::Path;

use crate::CodecError;
use crate::error::{InvalidArgument, Unsupported};

/// The magic every npy file starts with.
pub const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Headers longer than this are refused (numpy writes a few hundred bytes).
const MAX_HEADER: usize = 1 << 20;

fn corrupt(offset: u64, reason: impl Into<String>) -> CodecError {
    CodecError::Corrupt {
        offset,
        reason: reason.into(),
    }
}

/// The parsed header of an npy file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    /// The dtype as written: `<f4`, or a structured `[('t', '<i8'), ...]` list.
    pub descr: String,
    /// Whether the data is in Fortran order.
    pub fortran_order: bool,
    /// The shape.
    pub shape: Vec<usize>,
    /// Where the data starts (bytes from the start of the file).
    pub data_offset: usize,
}

impl Header {
    /// Parses the header at the start of `bytes`.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] (with the byte position) for a missing magic, a truncated or
    /// malformed header; [`CodecError::Unsupported`] for an unknown format version.
    pub fn parse(bytes: &[u8]) -> Result<Header, CodecError> {
        Header::read(&mut &bytes[..])
    }

    /// Reads the header from `input`, leaving it at the first data byte.
    ///
    /// # Errors
    /// As [`Header::parse`]; [`CodecError::Io`].
    pub fn read(input: &mut impl Read) -> Result<Header, CodecError> {
        let mut pre = [0u8; 8];
        input
            .read_exact(&mut pre)
            .map_err(|_| corrupt(0, "truncated npy header"))?;
        if &pre[..6] != MAGIC {
            return Err(corrupt(0, "not an npy file (no \\x93NUMPY magic)"));
        }
        let (len, start) = match pre[6] {
            1 => {
                let mut l = [0u8; 2];
                input
                    .read_exact(&mut l)
                    .map_err(|_| corrupt(8, "truncated npy header"))?;
                (usize::from(u16::from_le_bytes(l)), 10usize)
            }
            2 | 3 => {
                let mut l = [0u8; 4];
                input
                    .read_exact(&mut l)
                    .map_err(|_| corrupt(8, "truncated npy header"))?;
                (u32::from_le_bytes(l) as usize, 12)
            }
            v => return Err(Unsupported::NpyVersion { major: v }.into()),
        };
        if len > MAX_HEADER {
            return Err(corrupt(8, "npy header implausibly long"));
        }
        let mut text = vec![0u8; len];
        input
            .read_exact(&mut text)
            .map_err(|_| corrupt(start as u64, "truncated npy header"))?;
        let text = std::str::from_utf8(&text)
            .map_err(|_| corrupt(start as u64, "npy header is not text"))?;
        Header::parse_dict(text, start + len)
    }

    /// Parses the header's dict literal; the data starts at `data_offset`.
    fn parse_dict(text: &str, data_offset: usize) -> Result<Header, CodecError> {
        let at = |reason: String| corrupt(8, format!("npy header: {reason}"));
        let descr = dict_value(text, "descr")
            .ok_or_else(|| at(format!("no `descr`: {}", text.trim())))?
            .trim()
            .trim_matches(|c| c == '\'' || c == '"')
            .to_owned();
        let fortran_order = match dict_value(text, "fortran_order").map(str::trim) {
            Some("False") => false,
            Some("True") => true,
            Some(other) => {
                return Err(at(format!(
                    "fortran_order: expected True or False, found `{other}`"
                )));
            }
            None => return Err(at(format!("no `fortran_order`: {}", text.trim()))),
        };
        let shape_text =
            dict_value(text, "shape").ok_or_else(|| at(format!("no `shape`: {}", text.trim())))?;
        let inner = shape_text
            .trim()
            .strip_prefix('(')
            .and_then(|s| s.strip_suffix(')'))
            .ok_or_else(|| at(format!("shape: expected a tuple, found `{shape_text}`")))?;
        let shape = inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| {
                s.trim_end_matches('L')
                    .parse::<usize>()
                    .map_err(|_| at(format!("shape: bad dimension `{s}`")))
            })
            .collect::<Result<Vec<usize>, CodecError>>()?;
        Ok(Header {
            descr,
            fortran_order,
            shape,
            data_offset,
        })
    }

    /// The number of elements, checked.
    ///
    /// # Errors
    /// [`CodecError::Corrupt`] when the shape's product overflows.
    pub fn elements(&self) -> Result<usize, CodecError> {
        self.shape
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .ok_or_else(|| corrupt(8, format!("npy shape {:?} overflows", self.shape)))
    }
}

/// The text of `key`'s value in a header's Python dict literal, up to the next top-level comma
/// or closing brace.
#[must_use]
pub fn dict_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    let pos = ['\'', '"'].iter().find_map(|q| {
        let pat = format!("{q}{key}{q}");
        text.find(&pat).map(|p| p + pat.len())
    })?;
    let rest = text[pos..].trim_start().strip_prefix(':')?;
    let mut depth = 0i32;
    for (i, c) in rest.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Some(rest[..i].trim()),
            _ => {}
        }
    }
    None
}

/// A format-1.0 header for `descr` (written as is: quote a simple dtype, `'<f4'`) and
/// `shape`, padded with spaces to `len` bytes in all (at least the next multiple of 64).
#[must_use]
pub fn header_bytes(descr: &str, shape: &[usize], len: usize) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let shape = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let dict = format!("{{'descr': {descr}, 'fortran_order': False, 'shape': {shape}, }}");
    // magic (6) + version (2) + length (2) + dict + '\n' is a multiple of 64.
    let total = (10 + dict.len() + 1).next_multiple_of(64).max(len);
    let mut h = Vec::with_capacity(total);
    h.extend_from_slice(MAGIC);
    h.extend_from_slice(&[1, 0]);
    // The header length of format 1.0 is a u16; the dict of a few dimensions is far shorter.
    h.extend_from_slice(&u16::try_from(total - 10).unwrap_or(u16::MAX).to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    h.resize(total - 1, b' ');
    h.push(b'\n');
    h
}

/// An array's values, C order.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `<u4`.
    U32(Vec<u32>),
    /// `<f4`.
    F32(Vec<f32>),
    /// `<f8`.
    F64(Vec<f64>),
}

impl NpyData {
    fn descr(&self) -> &'static str {
        match self {
            NpyData::U32(_) => "'<u4'",
            NpyData::F32(_) => "'<f4'",
            NpyData::F64(_) => "'<f8'",
        }
    }

    fn len(&self) -> usize {
        match self {
            NpyData::U32(v) => v.len(),
            NpyData::F32(v) => v.len(),
            NpyData::F64(v) => v.len(),
        }
    }
}

/// Encodes a C-order array (format 1.0, header padded to 64 bytes).
///
/// # Errors
/// [`CodecError::Invalid`] when the number of values does not match the shape.
pub fn encode(shape: &[usize], data: &NpyData) -> Result<Vec<u8>, CodecError> {
    let n: usize = shape.iter().product();
    if n != data.len() {
        return Err(InvalidArgument::NpyShape {
            shape: shape.to_vec(),
            need: n,
            have: data.len(),
        }
        .into());
    }
    let mut bytes = header_bytes(data.descr(), shape, 0);
    match data {
        NpyData::U32(v) => v
            .iter()
            .for_each(|x| bytes.extend_from_slice(&x.to_le_bytes())),
        NpyData::F32(v) => v
            .iter()
            .for_each(|x| bytes.extend_from_slice(&x.to_le_bytes())),
        NpyData::F64(v) => v
            .iter()
            .for_each(|x| bytes.extend_from_slice(&x.to_le_bytes())),
    }
    Ok(bytes)
}

/// Writes a C-order array to `path`.
///
/// # Errors
/// See [`encode`]; [`CodecError::Io`].
pub fn write(path: &Path, shape: &[usize], data: &NpyData) -> Result<(), CodecError> {
    std::fs::write(path, encode(shape, data)?)?;
    Ok(())
}

/// Reads a float32 or float64 array (either byte order) from `path` as f64: its shape and
/// values.
///
/// # Errors
/// [`CodecError::Io`]; as [`decode_f64`].
pub fn read_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>), CodecError> {
    decode_f64(&std::fs::read(path)?)
}

/// Reads a float32 array from `path` exactly: its shape and values.
///
/// # Errors
/// [`CodecError::Io`]; as [`decode_f64`], and another dtype than float32.
pub fn read_f32(path: &Path) -> Result<(Vec<usize>, Vec<f32>), CodecError> {
    let bytes = std::fs::read(path)?;
    let (h, data, big) = checked_data(&bytes, &[4])?;
    if h.descr.ends_with("f8") {
        return Err(Unsupported::NpyDtype {
            dtype: h.descr,
            expected: "expected float32",
        }
        .into());
    }
    let values = data
        .chunks_exact(4)
        .map(|c| {
            let b = [c[0], c[1], c[2], c[3]];
            if big {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            }
        })
        .collect();
    Ok((h.shape, values))
}

/// The header and the data bytes of a C-order float32/float64 array, and whether it is
/// big-endian; `sizes` are the element sizes accepted.
fn checked_data<'a>(
    bytes: &'a [u8],
    sizes: &[usize],
) -> Result<(Header, &'a [u8], bool), CodecError> {
    let h = Header::parse(bytes)?;
    if h.fortran_order && h.shape.iter().filter(|&&d| d > 1).count() > 1 {
        return Err(Unsupported::NpyFortranOrder { shape: h.shape }.into());
    }
    let (size, big) = match h.descr.as_str() {
        "<f4" | "=f4" | "f4" => (4, false),
        ">f4" => (4, true),
        "<f8" | "=f8" | "f8" => (8, false),
        ">f8" => (8, true),
        other => {
            return Err(Unsupported::NpyDtype {
                dtype: other.to_owned(),
                expected: "expected float32 or float64",
            }
            .into());
        }
    };
    if !sizes.contains(&size) {
        return Err(Unsupported::NpyDtype {
            dtype: h.descr,
            expected: "expected float32",
        }
        .into());
    }
    let need = h
        .elements()?
        .checked_mul(size)
        .ok_or_else(|| corrupt(8, "npy shape overflows"))?;
    let data = &bytes[h.data_offset..];
    if data.len() < need {
        return Err(corrupt(
            (h.data_offset + data.len()) as u64,
            format!(
                "npy data truncated: shape {:?} of {} needs {need} data bytes, the file has {}",
                h.shape,
                h.descr,
                data.len()
            ),
        ));
    }
    Ok((h, &data[..need], big))
}

/// Decodes a float32 or float64 npy array to f64.
///
/// # Errors
/// [`CodecError::Corrupt`] for a malformed or truncated file (with the byte position),
/// [`CodecError::Unsupported`] for another dtype or Fortran order.
pub fn decode_f64(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f64>), CodecError> {
    let (h, data, big) = checked_data(bytes, &[4, 8])?;
    let size = if h.descr.ends_with('4') { 4 } else { 8 };
    let values = if size == 4 {
        data.chunks_exact(4)
            .map(|c| {
                let b = [c[0], c[1], c[2], c[3]];
                f64::from(if big {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                })
            })
            .collect()
    } else {
        data.chunks_exact(8)
            .map(|c| {
                let b = [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]];
                if big {
                    f64::from_be_bytes(b)
                } else {
                    f64::from_le_bytes(b)
                }
            })
            .collect()
    };
    Ok((h.shape, values))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn with_header(header: &str, data: &[u8]) -> Vec<u8> {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&u16::try_from(header.len()).unwrap().to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(data);
        b
    }

    #[test]
    fn round_trips_and_aligns() {
        for data in [
            NpyData::U32(vec![1, 2, 3]),
            NpyData::F32(vec![1.0, 2.5, -3.0]),
            NpyData::F64(vec![1.0, 2.5, f64::NAN]),
        ] {
            let b = encode(&[3], &data).unwrap();
            let h = Header::parse(&b).unwrap();
            assert_eq!(h.data_offset % 64, 0);
            assert_eq!(h.shape, vec![3]);
            assert!(!h.fortran_order);
            if !matches!(data, NpyData::U32(_)) {
                let (shape, v) = decode_f64(&b).unwrap();
                assert_eq!(shape, vec![3]);
                assert_eq!(v[1], 2.5);
            }
        }
        assert!(encode(&[2, 2], &NpyData::F32(vec![1.0])).is_err());
        assert_eq!(header_bytes("'<f4'", &[2, 3], 192).len(), 192);
    }

    #[test]
    fn reads_other_writers_headers() {
        let data: Vec<u8> = [1.5f64, -2.0]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        let b = with_header(
            "{\"descr\": \">f8\", \"fortran_order\": False, \"shape\": (1, 2)}\n",
            &data,
        );
        assert_eq!(decode_f64(&b).unwrap(), (vec![1, 2], vec![1.5, -2.0]));
    }

    #[test]
    fn errors_say_what_is_wrong_and_where() {
        let err = |h: &str, d: &[u8]| decode_f64(&with_header(h, d)).unwrap_err().to_string();
        let e = err(
            "{'descr': '<i8', 'fortran_order': False, 'shape': (1,), }",
            &[0; 8],
        );
        assert!(e.contains("dtype `<i8`"), "{e}");
        let e = err(
            "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3), }",
            &[0; 48],
        );
        assert!(e.contains("Fortran order"), "{e}");
        let h = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
        let e = err(h, &[0; 40]);
        assert!(e.contains("truncated"), "{e}");
        assert!(e.contains(&format!("at byte {}", 10 + h.len() + 40)), "{e}");
        let e = err("{'descr': '<f8', 'fortran_order': False}", &[]);
        assert!(e.contains("no `shape`"), "{e}");
        assert!(decode_f64(b"hello world").is_err());
    }
}
