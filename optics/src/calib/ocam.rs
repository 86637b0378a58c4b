//! OCamCalib `calib_results.txt`: comment lines start with `#`; the data lines are, in order, the
//! direct polynomial (`ss`: count, then coefficients), the inverse polynomial (`invpol`), the
//! centre (row, column, 0-based), the affine parameters c d e, the image height and width.

use super::{Calibration, Camera, Result, Src};
use crate::model::{CameraModel, Ocam, Projection};
use nalgebra::Isometry3;

const FIELDS: [&str; 5] = ["ss", "invpol", "center", "affine", "size"];

pub(super) fn parse(src: &Src<'_>) -> Result<Calibration> {
    let mut data: Vec<(usize, Vec<f64>)> = Vec::with_capacity(5);
    for (i, raw) in src.text.lines().enumerate() {
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let field = FIELDS.get(data.len()).copied().unwrap_or("end");
        if field == "end" {
            return Err(src.syntax(Some(i + 1), "unexpected data after the image size"));
        }
        let nums = l
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .map_err(|_| src.key(Some(i + 1), field, format!("`{t}` is not a number")))
            })
            .collect::<Result<Vec<f64>>>()?;
        data.push((i + 1, nums));
    }
    if data.len() < FIELDS.len() {
        return Err(src.key(
            None,
            FIELDS[data.len()],
            "missing (expected ss, invpol, center, affine, size lines)",
        ));
    }
    let poly = |idx: usize| -> Result<Vec<f64>> {
        let (line, v) = &data[idx];
        let n = v.first().copied().unwrap_or(-1.0);
        if !(n >= 1.0 && n.fract() == 0.0 && v.len() == n as usize + 1) {
            return Err(src.key(
                Some(*line),
                FIELDS[idx],
                format!("expected a count then that many coefficients, found {} numbers after count {n}", v.len().saturating_sub(1)),
            ));
        }
        Ok(v[1..].to_vec())
    };
    let exactly = |idx: usize, n: usize| -> Result<&Vec<f64>> {
        let (line, v) = &data[idx];
        if v.len() != n {
            return Err(src.key(
                Some(*line),
                FIELDS[idx],
                format!("expected {n} numbers, found {}", v.len()),
            ));
        }
        Ok(v)
    };
    let ss = poly(0)?;
    let invpol = poly(1)?;
    let center = exactly(2, 2)?;
    let affine = exactly(3, 3)?;
    let size = exactly(4, 2)?;
    let dim = |x: f64| -> Result<u32> {
        if x >= 1.0 && x.fract() == 0.0 && x <= u32::MAX as f64 {
            Ok(x as u32)
        } else {
            Err(src.key(
                Some(data[4].0),
                "size",
                format!("`{x}` is not a positive integer"),
            ))
        }
    };
    let (height, width) = (dim(size[0])?, dim(size[1])?);
    let o = Ocam {
        ss,
        invpol,
        center_row: center[0],
        center_col: center[1],
        c: affine[0],
        d: affine[1],
        e: affine[2],
    };
    let model = CameraModel::new(width, height, Projection::Ocam(o)).map_err(|e| {
        let (field, line) = match e.param {
            "ss" => ("ss", data[0].0),
            "center_row" | "center_col" => ("center", data[2].0),
            "width" | "height" => ("size", data[4].0),
            _ => ("affine", data[3].0),
        };
        src.key(Some(line), field, format!("{}: {}", e.param, e.reason))
    })?;
    let name = src.stem();
    Ok(Calibration {
        reference: name.clone(),
        cameras: vec![Camera {
            name,
            model,
            t_cam_ref: Isometry3::identity(),
        }],
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::super::{CalibError, load, tests::write_temp};
    use super::*;
    use nalgebra::{Point2, Vector3};

    const CALIB: &str = "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world

5 -1.934003e+02 0.000000e+00 1.276703e-03 -3.087502e-06 7.540837e-09 

#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam

12 283.384916 170.392341 10.567785 23.164993 9.287245 -1.164101 3.453408 2.585627 -0.606315 -0.876401 -0.221342 -0.018223 

#center: \"row\" and \"column\", starting from 0 (C convention)

383.528871 510.712240

#affine parameters \"c\", \"d\", \"e\"

0.999695 -0.000153 0.000233

#image size: \"height\" and \"width\"

768 1024
";

    #[test]
    fn ocam_file() {
        let c = load(write_temp("calib_results.txt", CALIB)).unwrap();
        assert_eq!(c.cameras[0].name, "calib_results");
        let m = &c.cameras[0].model;
        assert_eq!((m.width(), m.height()), (1024, 768));
        let Projection::Ocam(o) = m.projection() else {
            panic!("not ocam")
        };
        assert_eq!(o.ss.len(), 5);
        assert_eq!(o.invpol.len(), 12);
        assert_eq!((o.center_row, o.center_col), (383.528871, 510.712240));
        // The centre pixel looks forward; projection inverts ss exactly.
        let ray = m.unproject(&Point2::new(510.712240, 383.528871)).unwrap();
        assert!((ray - Vector3::z()).norm() < 1e-12);
        let px = Point2::new(700.0, 500.0);
        let ray = m.unproject(&px).unwrap();
        let back = m.project(&ray).unwrap();
        assert!((back - px).norm() < 1e-6);
        assert!(m.fov_deg() > 180.0, "{}", m.fov_deg());
    }

    #[test]
    fn ocam_errors() {
        let err = |t: &str| load(write_temp("calib_results.txt", t)).unwrap_err();
        let e = err(&CALIB.replace("5 -1.934003e+02", "6 -1.934003e+02"));
        assert_eq!(e.key(), Some("ss"));
        assert_eq!(e.line(), Some(3));
        assert!(e.to_string().contains("calib_results.txt:3: ss:"), "{e}");
        let e = err(&CALIB.replace("0.999695 -0.000153", "0.999695 x"));
        assert_eq!(e.key(), Some("affine"));
        assert_eq!(e.line(), Some(15));
        let e = err(&CALIB.replace("768 1024", ""));
        assert_eq!(e.key(), Some("size"));
        let e = err(&CALIB.replace("768 1024", "768 1024\n1"));
        assert!(
            matches!(e, CalibError::Syntax { line: Some(20), .. }),
            "{e:?}"
        );
        let e = err(&CALIB.replace("5 -1.934003e+02", "5 1.934003e+02"));
        assert_eq!(e.key(), Some("ss"));
    }
}
