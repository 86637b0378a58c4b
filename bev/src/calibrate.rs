//! Extrinsic calibration: a camera's pose from ground-point correspondences through its lens
//! model.
//!
//! Correspondence files are CSV, one line per point: `camera,u_px,v_px,x_m,y_m` (a header line
//! starting with `camera` and lines starting with `#` are skipped): the pixel where the ground
//! point `(x_m, y_m)` (vehicle frame, on the rig's ground plane) appears in camera `camera`.
//!
//! Per camera (4 or more points): initial poses from a planar homography between the ground
//! points and the bearings of their pixels (those within 87 degrees of the optical axis, via
//! the lens's exact inverse), the rig's prior pose when it has one, and, when there are too few
//! points for a homography, a ring of guesses around the points; each is refined by
//! Levenberg-Marquardt (Gauss-Newton with damping) on the reprojection error in pixels through
//! the lens model (numeric Jacobian); the pose with the smallest error wins.

use panoptes_optics::CameraModel;
use panoptes_optics::nalgebra::{
    DMatrix, Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
    Vector6,
};

use crate::rig::Pose;
use crate::{BevError, RigReason};

/// One correspondence: pixel `(u, v)` of ground point `(x, y)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// Source pixel, x.
    pub u_px: f64,
    /// Source pixel, y.
    pub v_px: f64,
    /// Ground point, vehicle x, metres.
    pub x_m: f64,
    /// Ground point, vehicle y, metres.
    pub y_m: f64,
}

/// Parses a correspondence CSV into `(camera, point)` pairs.
pub fn parse_csv(text: &str, origin: &str) -> Result<Vec<(String, Correspondence)>, BevError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("camera") {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let bad = || BevError::Rig {
            path: origin.into(),
            line: Some(i + 1),
            reason: RigReason::Correspondence {
                text: line.to_owned(),
            },
        };
        if f.len() != 5 {
            return Err(bad());
        }
        let num = |s: &str| {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(bad)
        };
        out.push((
            f[0].to_owned(),
            Correspondence {
                u_px: num(f[1])?,
                v_px: num(f[2])?,
                x_m: num(f[3])?,
                y_m: num(f[4])?,
            },
        ));
    }
    Ok(out)
}

/// The result of calibrating one camera.
#[derive(Debug, Clone, Copy)]
pub struct Estimate {
    /// The pose.
    pub pose: Pose,
    /// RMS reprojection error, pixels.
    pub rms_px: f64,
    /// Largest reprojection error, pixels.
    pub max_px: f64,
    /// Points used.
    pub points: usize,
}

/// `camera from vehicle` as rotation and translation.
#[derive(Debug, Clone, Copy)]
struct CamFromVehicle {
    r: Rotation3<f64>,
    t: Vector3<f64>,
}

impl CamFromVehicle {
    fn perturbed(&self, d: &Vector6<f64>) -> CamFromVehicle {
        let w = Vector3::new(d[0], d[1], d[2]);
        CamFromVehicle {
            r: Rotation3::new(w) * self.r,
            t: self.t + Vector3::new(d[3], d[4], d[5]),
        }
    }

    fn pose(&self) -> Pose {
        let iso = Isometry3::from_parts(
            Translation3::from(self.t),
            UnitQuaternion::from_rotation_matrix(&self.r),
        );
        Pose {
            vehicle_from_cam: iso.inverse(),
        }
    }

    fn from_pose(p: &Pose) -> CamFromVehicle {
        let inv = p.vehicle_from_cam.inverse();
        CamFromVehicle {
            r: inv.rotation.to_rotation_matrix(),
            t: inv.translation.vector,
        }
    }
}

/// Penalty residual of a point the model cannot project, pixels.
const INVALID_PX: f64 = 1e4;

fn residuals(
    model: &CameraModel,
    pts: &[Correspondence],
    z: f64,
    p: &CamFromVehicle,
    out: &mut [f64],
) {
    for (i, c) in pts.iter().enumerate() {
        let pc = p.r * Vector3::new(c.x_m, c.y_m, z) + p.t;
        match model.project(&pc) {
            Some(px) => {
                out[2 * i] = px.x - c.u_px;
                out[2 * i + 1] = px.y - c.v_px;
            }
            None => {
                out[2 * i] = INVALID_PX;
                out[2 * i + 1] = INVALID_PX;
            }
        }
    }
}

fn cost(r: &[f64]) -> f64 {
    r.iter().map(|v| v * v).sum()
}

/// Levenberg-Marquardt from `start`.
fn refine(
    model: &CameraModel,
    pts: &[Correspondence],
    z: f64,
    start: CamFromVehicle,
) -> (CamFromVehicle, f64) {
    let m = 2 * pts.len();
    let mut p = start;
    let mut r = vec![0.0; m];
    residuals(model, pts, z, &p, &mut r);
    let mut c = cost(&r);
    let mut lambda = 1e-3;
    let mut j = DMatrix::<f64>::zeros(m, 6);
    let (mut rp, mut rm) = (vec![0.0; m], vec![0.0; m]);
    for _ in 0..200 {
        for k in 0..6 {
            let h = 1e-7;
            let mut d = Vector6::zeros();
            d[k] = h;
            residuals(model, pts, z, &p.perturbed(&d), &mut rp);
            d[k] = -h;
            residuals(model, pts, z, &p.perturbed(&d), &mut rm);
            for i in 0..m {
                j[(i, k)] = (rp[i] - rm[i]) / (2.0 * h);
            }
        }
        let rv = panoptes_optics::nalgebra::DVector::from_column_slice(&r);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * rv;
        let mut improved = false;
        for _ in 0..12 {
            let mut a = jtj.clone();
            for k in 0..6 {
                a[(k, k)] += lambda * (jtj[(k, k)] + 1e-9);
            }
            let Some(step) = a.lu().solve(&(-&g)) else {
                lambda *= 10.0;
                continue;
            };
            let d = Vector6::from_iterator(step.iter().copied());
            let cand = p.perturbed(&d);
            let mut rc = vec![0.0; m];
            residuals(model, pts, z, &cand, &mut rc);
            let cc = cost(&rc);
            if cc < c {
                let done = (c - cc) < 1e-14 * c.max(1e-30) || d.norm() < 1e-13;
                p = cand;
                r = rc;
                c = cc;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if done {
                    return (p, c);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    (p, c)
}

/// A pose from the homography between ground points and bearings (z > 0 ones).
fn homography_init(model: &CameraModel, pts: &[Correspondence], z: f64) -> Option<CamFromVehicle> {
    let min_cos = 3f64.to_radians().sin();
    let mut ground = Vec::new();
    let mut image = Vec::new();
    for c in pts {
        let ray = model.unproject(&Point2::new(c.u_px, c.v_px))?;
        if ray.z > min_cos * ray.norm() {
            ground.push((c.x_m, c.y_m));
            image.push((ray.x / ray.z, ray.y / ray.z));
        }
    }
    if ground.len() < 4 {
        return None;
    }
    // Hartley normalisation.
    let norm = |p: &[(f64, f64)]| {
        let n = p.len() as f64;
        let (mx, my) = p
            .iter()
            .fold((0.0, 0.0), |a, q| (a.0 + q.0 / n, a.1 + q.1 / n));
        let d = p
            .iter()
            .map(|q| ((q.0 - mx).powi(2) + (q.1 - my).powi(2)).sqrt())
            .sum::<f64>()
            / n;
        let s = if d > 0.0 {
            std::f64::consts::SQRT_2 / d
        } else {
            1.0
        };
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let (tg, ti) = (norm(&ground), norm(&image));
    let n = ground.len();
    let mut a = DMatrix::<f64>::zeros(2 * n.max(5), 9);
    for (k, (g, m)) in ground.iter().zip(&image).enumerate() {
        let g = tg * Vector3::new(g.0, g.1, 1.0);
        let m = ti * Vector3::new(m.0, m.1, 1.0);
        let (x, y) = (g.x, g.y);
        let (u, v) = (m.x, m.y);
        let r0 = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u];
        let r1 = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v];
        for c in 0..9 {
            a[(2 * k, c)] = r0[c];
            a[(2 * k + 1, c)] = r1[c];
        }
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    let (imin, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|x, y| x.1.total_cmp(y.1))?;
    let h = vt.row(imin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = ti.try_inverse()? * hn * tg;
    let (h1, h2, h3) = (
        hm.column(0).into_owned(),
        hm.column(1).into_owned(),
        hm.column(2).into_owned(),
    );
    let mut lambda = 2.0 / (h1.norm() + h2.norm());
    // Points must lie in front of the camera.
    let (gx, gy) = ground[0];
    if (lambda * (h1 * gx + h2 * gy + h3)).z < 0.0 {
        lambda = -lambda;
    }
    let r1 = h1 * lambda;
    let r2 = h2 * lambda;
    let r3 = r1.cross(&r2);
    let raw = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = raw.svd(true, true);
    let mut r = svd.u? * svd.v_t?;
    if r.determinant() < 0.0 {
        r = -r;
    }
    let r = Rotation3::from_matrix_unchecked(r);
    // p_c = X r1 + Y r2 + (z r3 + t)  =>  t = lambda h3 - z r3.
    let t = h3 * lambda - r.matrix().column(2) * z;
    Some(CamFromVehicle { r, t })
}

/// Guesses all around the points (used when a homography is impossible).
fn ring_inits(pts: &[Correspondence], z: f64) -> Vec<CamFromVehicle> {
    let n = pts.len() as f64;
    let (cx, cy) = pts
        .iter()
        .fold((0.0, 0.0), |a, c| (a.0 + c.x_m / n, a.1 + c.y_m / n));
    let mut out = Vec::new();
    for yaw in (0..8).map(|k| f64::from(k) * 45.0) {
        for pitch in [20.0, 45.0, 70.0] {
            let dir = Vector3::new(yaw.to_radians().cos(), yaw.to_radians().sin(), 0.0);
            let centre = Vector3::new(cx, cy, z + 1.0) - dir * 1.5;
            let pose = Pose::from_ypr([centre.x, centre.y, centre.z], yaw, pitch, 0.0);
            out.push(CamFromVehicle::from_pose(&pose));
        }
    }
    out
}

/// Estimates one camera's pose from `pts` (at least 4) on the ground plane `z = ground_z_m`.
pub fn estimate_pose(
    model: &CameraModel,
    pts: &[Correspondence],
    ground_z_m: f64,
    prior: Option<&Pose>,
) -> Result<Estimate, BevError> {
    if pts.len() < 4 {
        return Err(BevError::TooFewCorrespondences { count: pts.len() });
    }
    let mut starts = Vec::new();
    if let Some(h) = homography_init(model, pts, ground_z_m) {
        starts.push(h);
    }
    if let Some(p) = prior {
        starts.push(CamFromVehicle::from_pose(p));
    }
    if starts.is_empty() {
        starts = ring_inits(pts, ground_z_m);
    }
    let mut best: Option<(CamFromVehicle, f64)> = None;
    for s in starts {
        let (p, c) = refine(model, pts, ground_z_m, s);
        if best.as_ref().is_none_or(|b| c < b.1) {
            best = Some((p, c));
        }
    }
    let (p, _) = best.ok_or(BevError::NoInitialPose)?;
    let mut r = vec![0.0; 2 * pts.len()];
    residuals(model, pts, ground_z_m, &p, &mut r);
    let errs: Vec<f64> = r.chunks(2).map(|e| e[0].hypot(e[1])).collect();
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    let max = errs.iter().copied().fold(0.0, f64::max);
    if max >= INVALID_PX {
        return Err(BevError::NoPoseFits);
    }
    Ok(Estimate {
        pose: p.pose(),
        rms_px: rms,
        max_px: max,
        points: pts.len(),
    })
}

/// The pixel at which `camera` (pose, model) sees ground point `(x, y, z)`.
#[must_use]
pub fn project_ground(
    model: &CameraModel,
    pose: &Pose,
    x: f64,
    y: f64,
    z: f64,
) -> Option<Point2<f64>> {
    let pc = pose.vehicle_from_cam.inverse() * Point3::new(x, y, z);
    model.project(&pc.coords).filter(|p| {
        p.x >= 0.0
            && p.y >= 0.0
            && p.x <= f64::from(model.width()) - 1.0
            && p.y <= f64::from(model.height()) - 1.0
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;
    use crate::sim::{sim_model, sim_poses};

    /// Ground points on a grid that the camera sees, with their exact pixels.
    fn points(model: &CameraModel, pose: &Pose) -> Vec<Correspondence> {
        let mut v = Vec::new();
        for i in -8..=8 {
            for j in -8..=8 {
                let (x, y) = (f64::from(i) * 0.6, f64::from(j) * 0.6);
                if x.abs() < 1.2 && y.abs() < 0.7 {
                    continue;
                }
                if let Some(p) = project_ground(model, pose, x, y, 0.0) {
                    v.push(Correspondence {
                        u_px: p.x,
                        v_px: p.y,
                        x_m: x,
                        y_m: y,
                    });
                }
            }
        }
        v
    }

    #[test]
    fn exact_points_recover_the_simulated_poses() {
        let model = sim_model(1280, 800).unwrap();
        for truth in sim_poses() {
            let all = points(&model, &truth);
            // Eight points scattered over the view (not on one grid line), no prior.
            let pts: Vec<_> = (0..8).map(|k| all[(k * 7919 + 3) % all.len()]).collect();
            let est = estimate_pose(&model, &pts, 0.0, None).unwrap();
            let (dt, dr) = est.pose.error_to(&truth);
            assert!(
                dt < 0.01 && dr < 0.2,
                "{dt} m {dr} deg rms {} n {}",
                est.rms_px,
                pts.len()
            );
            assert!(est.rms_px < 1e-3, "{}", est.rms_px);
        }
    }

    #[test]
    fn noisy_points_degrade_gracefully() {
        let model = sim_model(1280, 800).unwrap();
        let mut rng = 12345u64;
        let mut gauss = || {
            // Box-Muller on a xorshift.
            let mut u = || {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                (rng >> 11) as f64 / (1u64 << 53) as f64
            };
            let (a, b) = (u().max(1e-12), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        for truth in sim_poses() {
            let pts: Vec<_> = points(&model, &truth)
                .into_iter()
                .map(|mut c| {
                    c.u_px += 0.5 * gauss();
                    c.v_px += 0.5 * gauss();
                    c
                })
                .collect();
            let est = estimate_pose(&model, &pts, 0.0, None).unwrap();
            let (dt, dr) = est.pose.error_to(&truth);
            assert!(
                dt < 0.03 && dr < 0.5,
                "{} points: {dt} m {dr} deg",
                pts.len()
            );
            assert!(est.rms_px < 1.0, "{}", est.rms_px);
        }
    }

    #[test]
    fn csv() {
        let pts = parse_csv(
            "camera,u_px,v_px,x_m,y_m\n# c\nfront, 1, 2, 3.5, -4\n",
            "p.csv",
        )
        .unwrap();
        assert_eq!(pts[0].0, "front");
        assert_eq!(pts[0].1.y_m, -4.0);
        let e = parse_csv("front,1,2\n", "p.csv").unwrap_err();
        assert!(
            matches!(&e, BevError::Rig { line: Some(1), reason: RigReason::Correspondence { text }, .. } if text == "front,1,2"),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            "p.csv:1: expected camera,u_px,v_px,x_m,y_m, got \"front,1,2\""
        );
    }
}
