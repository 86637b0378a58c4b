//! Calibration import: the project's TOML, Kalibr camchain YAML, Basalt JSON, OpenCV FileStorage
//! YAML/JSON, OCamCalib `calib_results.txt`.
//!
//! [`load`] picks the format by extension and content. Every error names the file, the key
//! (`cam1.intrinsics`, `value0.intrinsics[0].camera_type`, ...) and, where it can be found, the
//! line: `FILE:LINE: key: reason`.
//!
//! Each camera comes with `T_cam_ref`, the rigid transform taking points in the calibration's
//! reference frame ([`Calibration::reference`]) to the camera frame:
//! - own TOML: `t_cam_ref` as given (identity when absent), reference from `reference` (default
//!   `"rig"`);
//! - Kalibr: reference `cam0`, `T_cn_ref = T_cn_cnm1 * T_cnm1_ref` along the chain;
//! - Basalt: reference `imu`, `T_cam_imu = T_imu_cam^-1`;
//! - OpenCV, OCamCalib (one camera): identity, reference = the camera.

mod basalt;
mod kalibr;
mod ocam;
mod opencv;
mod own;

use crate::model::CameraModel;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;
use std::fmt;
use std::path::{Path, PathBuf};

pub use own::to_toml;

/// One calibrated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// The camera's name in the file (Kalibr's `cam0`, `cam1`, ...; Basalt's index as `camN`;
    /// the own TOML's `name`, default `camN`; the file stem for single-camera formats).
    pub name: String,
    /// Image size, projection and lens field of view.
    pub model: CameraModel,
    /// Reference frame to camera frame (`p_cam = t_cam_ref * p_ref`).
    pub t_cam_ref: Isometry3<f64>,
}

/// The cameras of one calibration file.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Name of the frame the `t_cam_ref` refer to (`cam0`, `imu`, `rig`, ...).
    pub reference: String,
    /// The cameras in file order.
    pub cameras: Vec<Camera>,
}

impl Calibration {
    /// The camera called `name`, if any (the first one if names repeat).
    pub fn camera(&self, name: &str) -> Option<&Camera> {
        self.cameras.iter().find(|c| c.name == name)
    }
}

/// The calibration file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// The project's own TOML (see [`to_toml`] and the crate doc).
    Toml,
    /// Kalibr camchain YAML.
    Kalibr,
    /// Basalt calibration JSON.
    Basalt,
    /// OpenCV FileStorage YAML (`%YAML:1.0`, `!!opencv-matrix`).
    OpenCvYaml,
    /// OpenCV FileStorage JSON (`"type_id": "opencv-matrix"`).
    OpenCvJson,
    /// OCamCalib `calib_results.txt`.
    Ocam,
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Format::Toml => "panoptes TOML",
            Format::Kalibr => "Kalibr camchain YAML",
            Format::Basalt => "Basalt JSON",
            Format::OpenCvYaml => "OpenCV FileStorage YAML",
            Format::OpenCvJson => "OpenCV FileStorage JSON",
            Format::Ocam => "OCamCalib calib_results.txt",
        })
    }
}

impl Format {
    /// Guesses the format from the file name and its text.
    pub fn detect(path: &Path, text: &str) -> Option<Format> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let head = text.trim_start_matches('\u{feff}').trim_start();
        let json = || {
            if text.contains("\"value0\"") {
                Format::Basalt
            } else {
                Format::OpenCvJson
            }
        };
        let yaml = || {
            if head.starts_with("%YAML:") || text.contains("opencv-matrix") {
                Format::OpenCvYaml
            } else if text.contains("camera_model")
                || head.starts_with("cam0:")
                || text.contains("\ncam0:")
            {
                Format::Kalibr
            } else {
                Format::OpenCvYaml
            }
        };
        match ext.as_deref() {
            Some("toml") => return Some(Format::Toml),
            Some("json") => return Some(json()),
            Some("yaml" | "yml") => return Some(yaml()),
            _ => {}
        }
        if head.starts_with('{') {
            Some(json())
        } else if head.starts_with("%YAML") || text.contains("opencv-matrix") {
            Some(Format::OpenCvYaml)
        } else if text.contains("polynomial coefficients") || ext.as_deref() == Some("txt") {
            Some(Format::Ocam)
        } else if text
            .lines()
            .any(|l| matches!(l.trim(), "[camera]" | "[[camera]]"))
        {
            Some(Format::Toml)
        } else if head.starts_with("cam0:") || text.contains("\ncam0:") {
            Some(Format::Kalibr)
        } else {
            None
        }
    }
}

/// Why a calibration could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file cannot be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file does not parse as its format.
    #[error("{}{}: {message}", path.display(), at(*line))]
    Syntax {
        /// The file.
        path: PathBuf,
        /// 1-based line of the error, when the parser gives one.
        line: Option<usize>,
        /// The parser's message.
        message: String,
    },
    /// A key is missing, has the wrong type or an impossible value.
    #[error("{}{}: {key}: {message}", path.display(), at(*line))]
    Key {
        /// The file.
        path: PathBuf,
        /// 1-based line of the key (or of its table when the key is missing), when found.
        line: Option<usize>,
        /// Dotted path of the key (`cam1.intrinsics`, `value0.intrinsics[0].camera_type`).
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// A key's value has the wrong type or shape (the leaf keeps what exactly).
    #[error("{}{}: {key}: {source}", path.display(), at(*line))]
    Value {
        /// The file.
        path: PathBuf,
        /// 1-based line of the key, when found.
        line: Option<usize>,
        /// Dotted path of the key.
        key: String,
        /// What is wrong with its value.
        source: Box<ValueError>,
    },
    /// [`Format::detect`] recognises neither the extension nor the content.
    #[error("{}: cannot tell the calibration format (expected .toml, Kalibr or OpenCV .yaml, Basalt or OpenCV .json, OCamCalib .txt)", path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
}

fn at(line: Option<usize>) -> String {
    line.map(|l| format!(":{l}")).unwrap_or_default()
}

impl CalibError {
    /// The key an error is about, if any.
    pub fn key(&self) -> Option<&str> {
        match self {
            CalibError::Key { key, .. } | CalibError::Value { key, .. } => Some(key),
            _ => None,
        }
    }

    /// The 1-based line an error is about, if known.
    pub fn line(&self) -> Option<usize> {
        match self {
            CalibError::Syntax { line, .. }
            | CalibError::Key { line, .. }
            | CalibError::Value { line, .. } => *line,
            _ => None,
        }
    }
}

/// The result of calibration import: errors are [`CalibError`]s.
pub type Result<T, E = CalibError> = std::result::Result<T, E>;

/// Reads a calibration file, picking the format by extension and content.
pub fn load(path: impl AsRef<Path>) -> Result<Calibration> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| CalibError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format = Format::detect(path, &text).ok_or_else(|| CalibError::UnknownFormat {
        path: path.to_path_buf(),
    })?;
    parse(&text, format, path)
}

/// Parses calibration text of a known format; `path` names it in errors (and gives the default
/// camera name for single-camera formats).
pub fn parse(text: &str, format: Format, path: &Path) -> Result<Calibration> {
    let src = Src { path, text };
    match format {
        Format::Toml => own::parse(&src),
        Format::Kalibr => kalibr::parse(&src),
        Format::Basalt => basalt::parse(&src),
        Format::OpenCvYaml => opencv::parse_yaml(&src),
        Format::OpenCvJson => opencv::parse_json(&src),
        Format::Ocam => ocam::parse(&src),
    }
}

/// The text being parsed, for errors.
pub(crate) struct Src<'a> {
    pub path: &'a Path,
    pub text: &'a str,
}

impl Src<'_> {
    pub fn syntax(&self, line: Option<usize>, message: impl Into<String>) -> CalibError {
        CalibError::Syntax {
            path: self.path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    pub fn value(
        &self,
        line: Option<usize>,
        key: impl Into<String>,
        source: ValueError,
    ) -> CalibError {
        CalibError::Value {
            path: self.path.to_path_buf(),
            line,
            key: key.into(),
            source: Box::new(source),
        }
    }

    pub fn key(
        &self,
        line: Option<usize>,
        key: impl Into<String>,
        message: impl Into<String>,
    ) -> CalibError {
        CalibError::Key {
            path: self.path.to_path_buf(),
            line,
            key: key.into(),
            message: message.into(),
        }
    }

    /// 1-based number of the first line at or after `from` (1-based) whose trimmed text satisfies
    /// `pred`.
    pub fn line_where(&self, from: usize, pred: impl Fn(&str) -> bool) -> Option<usize> {
        self.text
            .lines()
            .enumerate()
            .skip(from.saturating_sub(1))
            .find(|(_, l)| pred(l.trim()))
            .map(|(i, _)| i + 1)
    }

    /// Line of `key` (as `key:`, `"key"` or `key =`) at or after line `from`.
    pub fn line_of_key(&self, from: usize, key: &str) -> Option<usize> {
        self.line_where(from, |l| {
            let rest = if let Some(r) = l.strip_prefix('"').and_then(|r| r.strip_prefix(key)) {
                r.strip_prefix('"').unwrap_or("x")
            } else if let Some(r) = l.strip_prefix(key) {
                r
            } else {
                return false;
            };
            let rest = rest.trim_start();
            rest.starts_with(':') || rest.starts_with('=')
        })
    }

    /// The file stem, the default camera name of single-camera files.
    pub fn stem(&self) -> String {
        self.path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("cam0")
            .to_string()
    }
}

// ---- Helpers on JSON-like trees (YAML is converted to serde_json::Value). ----

/// Converts a YAML tree; tagged values (`!!opencv-matrix`) become their value with a `type_id`
/// key when they are mappings.
pub(crate) fn yaml_to_json(v: serde_yaml_ng::Value) -> Value {
    use serde_yaml_ng::Value as Y;
    match v {
        Y::Null => Value::Null,
        Y::Bool(b) => Value::Bool(b),
        Y::Number(n) => {
            if let Some(i) = n.as_i64() {
                Value::from(i)
            } else if let Some(u) = n.as_u64() {
                Value::from(u)
            } else {
                n.as_f64()
                    .and_then(serde_json::Number::from_f64)
                    .map(Value::Number)
                    .unwrap_or_else(|| Value::String(n.to_string()))
            }
        }
        Y::String(s) => Value::String(s),
        Y::Sequence(s) => Value::Array(s.into_iter().map(yaml_to_json).collect()),
        Y::Mapping(m) => {
            let mut out = serde_json::Map::new();
            for (k, v) in m {
                let key = match k {
                    Y::String(s) => s,
                    Y::Number(n) => n.to_string(),
                    Y::Bool(b) => b.to_string(),
                    other => format!("{other:?}"),
                };
                out.insert(key, yaml_to_json(v));
            }
            Value::Object(out)
        }
        Y::Tagged(t) => {
            let tag = t.tag.to_string();
            let mut inner = yaml_to_json(t.value);
            if let Value::Object(m) = &mut inner {
                m.insert(
                    "type_id".into(),
                    Value::String(tag.trim_start_matches('!').to_string()),
                );
            }
            inner
        }
    }
}

pub(crate) fn type_name(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "a mapping",
    }
}

/// What is wrong with one value of a calibration file (the leaf of [`CalibError::Value`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ValueError {
    /// The value has the wrong type.
    #[error("expected {expected}, found {found}")]
    Type {
        /// What the key takes.
        expected: &'static str,
        /// What the file has (`a string`, `a list`, ...).
        found: &'static str,
    },
    /// A number the parser cannot hold as a 64-bit float.
    #[error("not a number")]
    NotANumber,
    /// A size that is not a positive integer.
    #[error("expected a positive integer, found {0}")]
    NotASize(f64),
    /// One element of a list is wrong.
    #[error("[{index}]: {source}")]
    Element {
        /// 0-based position in the list.
        index: usize,
        /// What is wrong with it.
        source: Box<ValueError>,
    },
    /// One row of a list of rows is wrong.
    #[error("row {row}: {source}")]
    Row {
        /// 0-based row.
        row: usize,
        /// What is wrong with it.
        source: Box<ValueError>,
    },
    /// One field of a mapping is wrong (`data` of an OpenCV matrix).
    #[error("{field}: {source}")]
    Field {
        /// The field's name.
        field: &'static str,
        /// What is wrong with it.
        source: Box<ValueError>,
    },
    /// A mapping lacks a field it needs.
    #[error("{what} without `{field}`")]
    MissingField {
        /// The kind of mapping (`matrix`).
        what: &'static str,
        /// The missing field.
        field: &'static str,
    },
    /// A matrix whose declared shape does not fit its numbers, or whose rows differ in length.
    #[error("{rows}x{cols} matrix with {len} numbers")]
    Shape {
        /// Declared (or counted) rows.
        rows: usize,
        /// Declared (or derived) columns.
        cols: usize,
        /// Numbers in the data.
        len: usize,
    },
    /// A list of rows whose rows differ in length.
    #[error("rows of different lengths")]
    RaggedRows,
    /// A 4x4 transform with the wrong number of numbers.
    #[error("expected a 4x4 matrix, found {0} numbers")]
    NotFourByFour(usize),
    /// A homogeneous transform whose last row is not `[0, 0, 0, 1]`.
    #[error("last row must be [0, 0, 0, 1], found {0:?}")]
    LastRow([f64; 4]),
    /// A transform with a NaN or infinite entry.
    #[error("must be finite")]
    NotFinite,
    /// A rotation block that is not orthonormal with determinant +1.
    #[error("rotation part is not a rotation (|R^T R - I| = {error:.2e}, det = {det:.4})")]
    NotARotation {
        /// Largest entry of `|R^T R - I|`.
        error: f64,
        /// The block's determinant.
        det: f64,
    },
}

impl ValueError {
    fn boxed(self) -> Box<ValueError> {
        Box::new(self)
    }
}

pub(crate) fn as_num(v: &Value) -> std::result::Result<f64, ValueError> {
    match v {
        Value::Number(n) => n.as_f64().ok_or(ValueError::NotANumber),
        other => Err(ValueError::Type {
            expected: "a number",
            found: type_name(other),
        }),
    }
}

pub(crate) fn as_nums(v: &Value) -> std::result::Result<Vec<f64>, ValueError> {
    match v {
        Value::Array(a) => a
            .iter()
            .enumerate()
            .map(|(index, x)| {
                as_num(x).map_err(|e| ValueError::Element {
                    index,
                    source: e.boxed(),
                })
            })
            .collect(),
        other => Err(ValueError::Type {
            expected: "a list of numbers",
            found: type_name(other),
        }),
    }
}

pub(crate) fn as_size(v: &Value) -> std::result::Result<u32, ValueError> {
    let x = as_num(v)?;
    if x >= 1.0 && x <= u32::MAX as f64 && x.fract() == 0.0 {
        Ok(x as u32)
    } else {
        Err(ValueError::NotASize(x))
    }
}

/// A 4x4 row-major homogeneous transform to an isometry (the rotation must be orthonormal).
pub(crate) fn isometry_from_rows(rows: &[f64]) -> std::result::Result<Isometry3<f64>, ValueError> {
    if rows.len() != 16 {
        return Err(ValueError::NotFourByFour(rows.len()));
    }
    let r = Matrix3::from_fn(|i, j| rows[4 * i + j]);
    let t = Vector3::new(rows[3], rows[7], rows[11]);
    let last = [rows[12], rows[13], rows[14], rows[15]];
    if last
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > 1e-9)
    {
        return Err(ValueError::LastRow(last));
    }
    isometry_from(r, t)
}

pub(crate) fn isometry_from(
    r: Matrix3<f64>,
    t: Vector3<f64>,
) -> std::result::Result<Isometry3<f64>, ValueError> {
    if !(r.iter().all(|x| x.is_finite()) && t.iter().all(|x| x.is_finite())) {
        return Err(ValueError::NotFinite);
    }
    let error = (r.transpose() * r - Matrix3::identity()).abs().max();
    if error > 1e-4 || r.determinant() <= 0.0 {
        return Err(ValueError::NotARotation {
            error,
            det: r.determinant(),
        });
    }
    let rot = Rotation3::from_matrix_eps(&r, 1e-15, 100, Rotation3::identity());
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// Reads a number-list value (any nesting of lists) flat.
pub(crate) fn flatten_nums(v: &Value) -> std::result::Result<Vec<f64>, ValueError> {
    match v {
        Value::Array(a) if a.iter().all(|x| x.is_array()) => {
            let mut out = Vec::new();
            for (row, x) in a.iter().enumerate() {
                out.extend(as_nums(x).map_err(|e| ValueError::Row {
                    row,
                    source: e.boxed(),
                })?);
            }
            Ok(out)
        }
        other => as_nums(other),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Writes `text` to a fresh temporary file named `name` and returns its path.
    pub fn write_temp(name: &str, text: &str) -> PathBuf {
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "panoptes-optics-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join(name);
        std::fs::write(&path, text).expect("write temp");
        path
    }

    #[test]
    fn detects_formats() {
        let p = Path::new;
        assert_eq!(Format::detect(p("a.toml"), "[camera]"), Some(Format::Toml));
        assert_eq!(
            Format::detect(p("a.json"), "{\"value0\": {}}"),
            Some(Format::Basalt)
        );
        assert_eq!(
            Format::detect(p("a.json"), "{\"camera_matrix\": {}}"),
            Some(Format::OpenCvJson)
        );
        assert_eq!(
            Format::detect(p("a.yaml"), "%YAML:1.0\n---\n"),
            Some(Format::OpenCvYaml)
        );
        assert_eq!(
            Format::detect(p("camchain.yaml"), "cam0:\n  camera_model: pinhole\n"),
            Some(Format::Kalibr)
        );
        assert_eq!(
            Format::detect(
                p("calib_results.txt"),
                "#polynomial coefficients for the DIRECT mapping"
            ),
            Some(Format::Ocam)
        );
        assert_eq!(
            Format::detect(p("calib"), "%YAML:1.0\n"),
            Some(Format::OpenCvYaml)
        );
        assert_eq!(Format::detect(p("calib"), "hello"), None);
    }

    #[test]
    fn unknown_and_missing_files() {
        let path = write_temp("mystery.bin", "hello");
        let e = load(&path).unwrap_err();
        assert!(matches!(e, CalibError::UnknownFormat { .. }));
        assert!(e.to_string().contains("mystery.bin"));
        let e = load("/nonexistent/calib.toml").unwrap_err();
        assert!(matches!(e, CalibError::Io { .. }));
        assert!(e.to_string().starts_with("/nonexistent/calib.toml: "));
    }

    #[test]
    fn transforms() {
        let id = [
            1.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let iso = isometry_from_rows(&id).unwrap();
        assert_eq!(iso.translation.vector, Vector3::new(0.5, 0.0, -1.0));
        let mut bad = id;
        bad[0] = 2.0;
        assert!(matches!(
            isometry_from_rows(&bad).unwrap_err(),
            ValueError::NotARotation { .. }
        ));
        let mut bad = id;
        bad[15] = 2.0;
        assert_eq!(
            isometry_from_rows(&bad).unwrap_err(),
            ValueError::LastRow([0.0, 0.0, 0.0, 2.0])
        );
        assert!(isometry_from_rows(&id[..12]).is_err());
    }
}
