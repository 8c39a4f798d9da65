//! Umeyama alignment as evo's `geometry.umeyama_alignment` (datasets.md §6.3), and evo's
//! origin alignment.

use super::EvalError;
use super::geom::{Mat3, Pose, Vec3, det3, mat_mul, mat_vec};

/// A similarity transform `p ↦ s R p + t` (estimate frame → reference frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    /// `R`, row-major.
    pub rotation: Mat3,
    /// `t` (m).
    pub translation: Vec3,
    /// `s` (1 for SE(3)).
    pub scale: f64,
}

impl Sim3 {
    /// The identity.
    pub const IDENTITY: Sim3 = Sim3 {
        rotation: Pose::IDENTITY.rotation,
        translation: [0.0; 3],
        scale: 1.0,
    };

    /// Maps a point as evo applies an alignment: scale first, then the rigid part,
    /// `R (s p) + t`.
    pub fn act(&self, p: Vec3) -> Vec3 {
        let sp = [self.scale * p[0], self.scale * p[1], self.scale * p[2]];
        let r = mat_vec(&self.rotation, sp);
        [
            r[0] + self.translation[0],
            r[1] + self.translation[1],
            r[2] + self.translation[2],
        ]
    }

    /// Maps a pose as evo's `align` does: its translation is scaled by `s`, then the pose is
    /// left-multiplied by `(R, t)`.
    pub fn act_pose(&self, p: &Pose) -> Pose {
        let scaled = Pose {
            rotation: p.rotation,
            translation: [
                self.scale * p.translation[0],
                self.scale * p.translation[1],
                self.scale * p.translation[2],
            ],
        };
        Pose {
            rotation: self.rotation,
            translation: self.translation,
        }
        .compose(&scaled)
    }
}

/// How the estimate is aligned to the reference before errors are computed (evo's flags).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AlignMode {
    /// No alignment (evo's default).
    None,
    /// SE(3) Umeyama on positions (`evo_ape -a`); the usual choice for metric stereo.
    #[default]
    Se3,
    /// Sim(3) Umeyama on positions (`-as`).
    Sim3,
    /// Scale only (`-s` without `-a`): the Umeyama scale, no rotation or translation.
    ScaleOnly,
    /// Make the first poses coincide (`--align_origin`).
    Origin,
}

impl AlignMode {
    /// The name used on the command line and in JSON: `none`, `se3`, `sim3`, `scale`, `origin`.
    pub fn name(self) -> &'static str {
        match self {
            AlignMode::None => "none",
            AlignMode::Se3 => "se3",
            AlignMode::Sim3 => "sim3",
            AlignMode::ScaleOnly => "scale",
            AlignMode::Origin => "origin",
        }
    }

    /// Parses [`AlignMode::name`].
    pub fn from_name(s: &str) -> Option<AlignMode> {
        Some(match s {
            "none" => AlignMode::None,
            "se3" => AlignMode::Se3,
            "sim3" => AlignMode::Sim3,
            "scale" => AlignMode::ScaleOnly,
            "origin" => AlignMode::Origin,
            _ => return None,
        })
    }
}

/// The least-squares similarity mapping points `x[i]` onto `y[i]` (Umeyama 1991), computed as
/// evo does: means, `σx² = (1/n)Σ|x_i − μx|²`, `Σxy = (1/n)Σ(y_i − μy)(x_i − μx)ᵀ`,
/// `Σxy = U D Vᵀ`, `S = diag(1, 1, −1)` when `det U · det V < 0`, `R = U S Vᵀ`,
/// `s = tr(D S)/σx²` (or 1 without scale), `t = μy − s R μx`.
///
/// Errors: [`EvalError::TooFewPoses`] for fewer than 2 points (or unequal lengths),
/// [`EvalError::DegenerateAlignment`] when fewer than 2 singular values of `Σxy` exceed ε
/// (evo's rank test; e.g. all points equal) or `σx² = 0` with scale.
pub fn umeyama(x: &[Vec3], y: &[Vec3], with_scale: bool) -> Result<Sim3, EvalError> {
    if x.len() != y.len() {
        return Err(EvalError::InvalidOption(format!(
            "Umeyama needs point lists of equal length, got {} and {}",
            x.len(),
            y.len()
        )));
    }
    let n = x.len();
    if n < 2 {
        return Err(EvalError::TooFewPoses {
            what: "Umeyama alignment",
            need: 2,
            got: n,
        });
    }
    let nf = n as f64;
    let mean = |p: &[Vec3]| {
        let mut m = [0.0; 3];
        for v in p {
            for k in 0..3 {
                m[k] += v[k];
            }
        }
        [m[0] / nf, m[1] / nf, m[2] / nf]
    };
    let mx = mean(x);
    let my = mean(y);
    let mut sigma_x = 0.0;
    let mut cov = [[0.0f64; 3]; 3];
    for (a, b) in x.iter().zip(y) {
        let dx = [a[0] - mx[0], a[1] - mx[1], a[2] - mx[2]];
        let dy = [b[0] - my[0], b[1] - my[1], b[2] - my[2]];
        sigma_x += dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2];
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, c) in row.iter_mut().enumerate() {
                *c += dy[i] * dx[j];
            }
        }
    }
    let sigma_x = sigma_x / nf;
    for row in cov.iter_mut() {
        for c in row.iter_mut() {
            *c *= 1.0 / nf;
        }
    }
    let m = faer::Mat::<f64>::from_fn(3, 3, |i, j| cov[i][j]);
    let svd = m.svd().map_err(|_| EvalError::DegenerateAlignment {
        reason: "the SVD of the cross-covariance did not converge".into(),
    })?;
    let (u_ref, v_ref) = (svd.U(), svd.V());
    let s_ref = svd.S().column_vector();
    let u: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| u_ref[(i, j)]));
    let v: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| v_ref[(i, j)]));
    let d: Vec3 = std::array::from_fn(|i| s_ref[i]);
    let rank = d.iter().filter(|&&s| s > f64::EPSILON).count();
    if rank < 2 {
        return Err(EvalError::DegenerateAlignment {
            reason: format!(
                "the positions span fewer than 2 dimensions (covariance rank {rank}); \
                 the estimate or reference does not move"
            ),
        });
    }
    let mut s_diag = [1.0, 1.0, 1.0];
    if det3(&u) * det3(&v) < 0.0 {
        s_diag[2] = -1.0;
    }
    // R = U S Vᵀ
    let us: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| u[i][j] * s_diag[j]));
    let vt: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| v[j][i]));
    let r = mat_mul(&us, &vt);
    let c = if with_scale {
        if sigma_x <= 0.0 {
            return Err(EvalError::DegenerateAlignment {
                reason: "the estimate's positions have zero spread".into(),
            });
        }
        1.0 / sigma_x * (d[0] * s_diag[0] + d[1] * s_diag[1] + d[2] * s_diag[2])
    } else {
        1.0
    };
    let rmx = mat_vec(&r, mx);
    let t = [my[0] - c * rmx[0], my[1] - c * rmx[1], my[2] - c * rmx[2]];
    Ok(Sim3 {
        rotation: r,
        translation: t,
        scale: c,
    })
}

/// evo's `align_origin`: the rigid transform `ref_0 · est_0⁻¹` that puts the estimate's first
/// pose onto the reference's first pose.
pub fn origin_alignment(reference_first: &Pose, estimate_first: &Pose) -> Sim3 {
    let t = reference_first.compose(&estimate_first.inverse());
    Sim3 {
        rotation: t.rotation,
        translation: t.translation,
        scale: 1.0,
    }
}
