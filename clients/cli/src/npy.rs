//! Minimal numpy `.npy` reading and writing: C-order arrays of a few numeric dtypes, enough for
//! `panoptes events render` and `panoptes optics` (no structured dtypes; the event-file `.npy`
//! lives in panoptes-codec).
//!
//! ```
//! use panoptes_cli::npy::{NpyData, encode, decode_f64};
//! let bytes = encode(&[2, 3], &NpyData::F32(vec![0.0, 1.0, 2.0, 3.0, 4.0, f32::NAN])).unwrap();
//! let (shape, values) = decode_f64(&bytes).unwrap();
//! assert_eq!(shape, vec![2, 3]);
//! assert_eq!(values[4], 4.0);
//! assert!(values[5].is_nan());
//! ```

use std::path::Path;

use anyhow::{Context as _, bail};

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
            NpyData::U32(_) => "<u4",
            NpyData::F32(_) => "<f4",
            NpyData::F64(_) => "<f8",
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
/// The number of values does not match the shape, or the header is too long.
pub fn encode(shape: &[usize], data: &NpyData) -> anyhow::Result<Vec<u8>> {
    let n: usize = shape.iter().product();
    if n != data.len() {
        bail!("shape {shape:?} needs {n} values, have {}", data.len());
    }
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let shape_str = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape_str}, }}",
        data.descr()
    );
    // magic (6) + version (2) + length (2) + header + '\n' is a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let item = if matches!(data, NpyData::F64(_)) {
        8
    } else {
        4
    };
    let mut bytes = Vec::with_capacity(10 + header.len() + n * item);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&u16::try_from(header.len())?.to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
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
/// See [`encode`]; I/O failures (the message names the file).
pub fn write(path: &Path, shape: &[usize], data: &NpyData) -> anyhow::Result<()> {
    let bytes = encode(shape, data).with_context(|| format!("writing {}", path.display()))?;
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Reads a float32 or float64 array (either byte order) from `path` as f64: its shape and values.
///
/// # Errors
/// I/O failures, not an npy file, another dtype, Fortran order, a truncated file; each message
/// names the file.
pub fn read_f64(path: &Path) -> anyhow::Result<(Vec<usize>, Vec<f64>)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    decode_f64(&bytes).with_context(|| format!("{}", path.display()))
}

/// The parsed header of an npy file.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Header {
    descr: String,
    fortran_order: bool,
    shape: Vec<usize>,
    data_offset: usize,
}

fn parse_header(bytes: &[u8]) -> anyhow::Result<Header> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("not an npy file (no \\x93NUMPY magic)");
    }
    let major = bytes[6];
    let (len, start): (usize, usize) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            if bytes.len() < 12 {
                bail!("truncated npy header");
            }
            let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
            (usize::try_from(len)?, 12)
        }
        v => bail!("unsupported npy format version {v}"),
    };
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .context("truncated npy header")?;
    let text = std::str::from_utf8(&bytes[start..end]).context("npy header is not text")?;
    let descr = dict_value(text, "descr")?;
    let descr = descr
        .trim()
        .trim_matches(|c| c == '\'' || c == '"')
        .to_string();
    let fortran_order = match dict_value(text, "fortran_order")?.trim() {
        "False" => false,
        "True" => true,
        other => bail!("npy header: fortran_order: expected True or False, found `{other}`"),
    };
    let shape_text = dict_value(text, "shape")?;
    let inner = shape_text
        .trim()
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .with_context(|| format!("npy header: shape: expected a tuple, found `{shape_text}`"))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.trim_end_matches('L')
                .parse::<usize>()
                .with_context(|| format!("npy header: shape: bad dimension `{s}`"))
        })
        .collect::<anyhow::Result<Vec<usize>>>()?;
    Ok(Header {
        descr,
        fortran_order,
        shape,
        data_offset: end,
    })
}

/// The text of `key`'s value in the header's Python dict literal (up to the next top-level comma
/// or closing brace).
fn dict_value<'a>(text: &'a str, key: &str) -> anyhow::Result<&'a str> {
    let pos = [format!("'{key}'"), format!("\"{key}\"")]
        .iter()
        .find_map(|k| text.find(k.as_str()).map(|p| p + k.len()))
        .with_context(|| format!("npy header has no `{key}`: {}", text.trim()))?;
    let rest = text[pos..]
        .trim_start()
        .strip_prefix(':')
        .with_context(|| format!("npy header: `{key}` is not followed by `:`"))?;
    let mut depth = 0i32;
    for (i, c) in rest.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Ok(&rest[..i]),
            _ => {}
        }
    }
    bail!("npy header: `{key}` has no end")
}

/// Decodes a float32 or float64 npy array to f64.
///
/// # Errors
/// See [`read_f64`].
pub fn decode_f64(bytes: &[u8]) -> anyhow::Result<(Vec<usize>, Vec<f64>)> {
    let h = parse_header(bytes)?;
    if h.fortran_order && h.shape.iter().filter(|&&d| d > 1).count() > 1 {
        bail!(
            "array is in Fortran order (shape {:?}); save it in C order (numpy.ascontiguousarray)",
            h.shape
        );
    }
    let (size, big) = match h.descr.as_str() {
        "<f4" | "=f4" | "f4" => (4, false),
        ">f4" => (4, true),
        "<f8" | "=f8" | "f8" => (8, false),
        ">f8" => (8, true),
        other => bail!("dtype `{other}` is not supported: expected float32 or float64"),
    };
    let n = h
        .shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .context("shape overflows")?;
    let data = &bytes[h.data_offset..];
    let need = n.checked_mul(size).context("shape overflows")?;
    if data.len() < need {
        bail!(
            "truncated: shape {:?} of {} needs {need} data bytes, the file has {}",
            h.shape,
            h.descr,
            data.len()
        );
    }
    let data = &data[..need];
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
            let h = parse_header(&b).unwrap();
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
    fn errors_say_what_is_wrong() {
        let err = |h: &str, d: &[u8]| format!("{:#}", decode_f64(&with_header(h, d)).unwrap_err());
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
        let e = err(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }",
            &[0; 40],
        );
        assert!(e.contains("truncated"), "{e}");
        let e = err("{'descr': '<f8', 'fortran_order': False}", &[]);
        assert!(e.contains("no `shape`"), "{e}");
        assert!(decode_f64(b"hello world").is_err());
    }
}
