//! Principal curvatures by a Gaussian-weighted quadric fit (ALGORITHM.md 2.4).

use cmp_messages::Vec3;
use nalgebra::{Cholesky, Matrix2, Matrix6, SymmetricEigen, Vector2, Vector6};

use crate::cloud::PatchCloud;

/// The principal curvatures at the patch centre and their directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrincipalCurvatures {
    /// The algebraically larger curvature, 1/m. Negative where the surface bulges towards
    /// the sensor (a sphere of radius r: `-1/r`).
    pub k1: f64,
    /// The smaller curvature, `k2 <= k1`, 1/m.
    pub k2: f64,
    /// Unit direction of `k1` in B, perpendicular to the normal; its largest-magnitude
    /// component is positive. Zero when invalid.
    pub dir1: Vec3,
    /// Unit direction of `k2` in B, perpendicular to the normal, signed so that
    /// `(n, d1, d2)` is right-handed. Zero when invalid. Not exactly perpendicular to
    /// `dir1`: `|d1 . d2| <= D^2 + E^2` (see `slope`).
    pub dir2: Vec3,
    /// The fitted linear terms `(D, E)` of the quadric: the tilt of the fit against the
    /// normal. `d1` and `d2` are orthogonal exactly when both are zero.
    pub slope: [f64; 2],
    /// Whether the weighted normal equations were well conditioned.
    pub valid: bool,
}

impl PrincipalCurvatures {
    /// Monty's invalid result: zero curvatures and zero directions.
    pub fn invalid() -> Self {
        Self {
            k1: 0.0,
            k2: 0.0,
            dir1: Vec3::zeros(),
            dir2: Vec3::zeros(),
            slope: [0.0; 2],
            valid: false,
        }
    }
}

/// ALGORITHM.md 2.4 step 6: the fit is valid iff `cond_2(X^T W X) < 1 / eps`.
const MAX_CONDITION: f64 = 1.0 / f64::EPSILON;

/// Six unknowns need at least six points; below that the matrix is singular in exact
/// arithmetic, whatever rounding makes of its condition number.
const MIN_POINTS: usize = 6;

/// ALGORITHM.md 2.4: fits `h = A a^2 + B b^2 + C ab + D a + E b + F` to all on-mask
/// points in the tangent frame of `normal`, with weights `exp(-rho^2 / (2 sigma^2))`, and
/// returns the eigen-decomposition of `g^-1 b`.
pub fn principal_curvatures(
    cloud: &PatchCloud,
    normal: &Vec3,
    sigma_px: f64,
) -> PrincipalCurvatures {
    principal_curvatures_counted(cloud, normal, sigma_px).0
}

/// How much of the fit [`principal_curvatures`] computed, for the operation count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FitWork {
    /// Points whose moments were summed (0 when the fit was not attempted).
    pub points: usize,
    /// Entries of the Gaussian weight table.
    pub table: usize,
    /// Whether the normal matrix passed the condition test (the solve and the shape
    /// operator followed).
    pub solved: bool,
}

/// [`principal_curvatures`] and what it computed.
pub(crate) fn principal_curvatures_counted(
    cloud: &PatchCloud,
    normal: &Vec3,
    sigma_px: f64,
) -> (PrincipalCurvatures, FitWork) {
    if !cloud.centre_on_mask() || cloud.points().len() < MIN_POINTS {
        return (PrincipalCurvatures::invalid(), FitWork::default());
    }
    let (u, v) = tangent_basis(normal);
    // The Gaussian weight is separable in row and column offsets: a small table replaces
    // one `exp` per pixel.
    let max_offset = cloud
        .points()
        .iter()
        .map(|p| p.d_row.abs().max(p.d_col.abs()))
        .max()
        .unwrap_or(0);
    let factor: Vec<f64> = (0..=max_offset)
        .map(|d| (-f64::from(d * d) / (2.0 * sigma_px * sigma_px)).exp())
        .collect();
    // The normal equations `(sum w phi phi^T) beta = sum w phi h` with
    // phi = (a^2, b^2, ab, a, b, 1): every entry is a weighted moment `sum w a^i b^j h^k`,
    // so accumulate the 15 + 6 distinct moments rather than 36 + 6 products.
    let mut moments = [0.0; 15];
    let mut h_moments = [0.0; 6];
    for point in cloud.points() {
        let w = factor[point.d_row.unsigned_abs() as usize]
            * factor[point.d_col.unsigned_abs() as usize];
        let (a, b, h) = (
            point.offset.dot(&u),
            point.offset.dot(&v),
            point.offset.dot(normal),
        );
        let terms = monomials(a, b);
        for (moment, term) in moments.iter_mut().zip(terms) {
            *moment += w * term;
        }
        let wh = w * h;
        for (moment, term) in h_moments.iter_mut().zip(&terms[..6]) {
            *moment += wh * term;
        }
    }
    let normal_matrix = Matrix6::from_fn(|p, q| {
        let ((i1, j1), (i2, j2)) = (FEATURE_EXPONENTS[p], FEATURE_EXPONENTS[q]);
        moments[monomial_index(i1 + i2, j1 + j2)]
    });
    let rhs = Vector6::from_fn(|p, _| {
        let (i, j) = FEATURE_EXPONENTS[p];
        h_moments[monomial_index(i, j)]
    });
    let mut work = FitWork {
        points: cloud.points().len(),
        table: factor.len(),
        solved: false,
    };
    let result = match fit_and_decompose(&normal_matrix, &rhs, &u, &v, normal, &mut work.solved) {
        Some(result) if is_finite(&result) => result,
        _ => PrincipalCurvatures::invalid(),
    };
    (result, work)
}

/// The fit's features `phi = (a^2, b^2, ab, a, b, 1)` as exponents `(i, j)` of `a^i b^j`.
const FEATURE_EXPONENTS: [(usize, usize); 6] = [(2, 0), (0, 2), (1, 1), (1, 0), (0, 1), (0, 0)];

/// The position of `a^i b^j` in [`monomials`]: by degree, then by the power of b.
fn monomial_index(i: usize, j: usize) -> usize {
    let degree = i + j;
    degree * (degree + 1) / 2 + j
}

/// `a^i b^j` for `i + j <= 4`, ordered by [`monomial_index`].
fn monomials(a: f64, b: f64) -> [f64; 15] {
    let (a2, ab, b2) = (a * a, a * b, b * b);
    [
        1.0,
        a,
        b,
        a2,
        ab,
        b2,
        a2 * a,
        a2 * b,
        a * b2,
        b2 * b,
        a2 * a2,
        a2 * ab,
        a2 * b2,
        ab * b2,
        b2 * b2,
    ]
}

/// ALGORITHM.md 2.4 step 3: `u = normalize(1, 0, -n_x / n_z)` if `n_z != 0` (exact
/// test), else `(0, 0, 1)`; `v = normalize(n x u)`.
fn tangent_basis(normal: &Vec3) -> (Vec3, Vec3) {
    let u = if normal.z != 0.0 {
        Vec3::new(1.0, 0.0, -normal.x / normal.z).normalize()
    } else {
        Vec3::z()
    };
    (u, normal.cross(&u).normalize())
}

fn fit_and_decompose(
    normal_matrix: &Matrix6<f64>,
    rhs: &Vector6<f64>,
    u: &Vec3,
    v: &Vec3,
    normal: &Vec3,
    solved: &mut bool,
) -> Option<PrincipalCurvatures> {
    // ALGORITHM.md 2.4 step 6: Monty's validity test on the unscaled matrix. For a
    // symmetric matrix the singular values are the eigenvalue magnitudes.
    let eigenvalues = normal_matrix.symmetric_eigenvalues();
    let largest = eigenvalues.iter().fold(0.0f64, |m, l| m.max(l.abs()));
    let smallest = eigenvalues
        .iter()
        .fold(f64::INFINITY, |m, l| m.min(l.abs()));
    let condition = largest / smallest;
    if condition.is_nan() || condition >= MAX_CONDITION {
        return None;
    }
    *solved = true;
    // Any solver may be used (2.4 step 6). The columns span ~1e-5 m^2 to 1, so solve the
    // Jacobi-scaled system `(S M S) y = S r`, `beta = S y`, whose condition number is
    // many orders smaller.
    let scale = normal_matrix.diagonal().map(|d| 1.0 / d.sqrt());
    let scaled = Matrix6::from_fn(|i, j| normal_matrix[(i, j)] * scale[i] * scale[j]);
    let y = Cholesky::new(scaled)?.solve(&rhs.component_mul(&scale));
    let [a, b, c, d, e, _f]: [f64; 6] = y.component_mul(&scale).into();
    // Step 7: the forms (Monty omits the 1/sqrt(1 + D^2 + E^2) factor).
    let first_form = Matrix2::new(1.0 + d * d, d * e, d * e, 1.0 + e * e);
    let second_form = Matrix2::new(2.0 * a, c, c, 2.0 * b);
    // Step 8: g^-1 b as a symmetric problem, L = chol(g): eig(L^-1 b L^-T), x = L^-T y.
    let l = Cholesky::new(first_form)?.unpack();
    let l_inv = l.try_inverse()?;
    let eigen = SymmetricEigen::new(l_inv * second_form * l_inv.transpose());
    let (first, second) = if eigen.eigenvalues[0] >= eigen.eigenvalues[1] {
        (0, 1)
    } else {
        (1, 0)
    };
    let direction = |i: usize| -> Option<Vec3> {
        let x: Vector2<f64> = l_inv.transpose() * eigen.eigenvectors.column(i);
        let x = x.try_normalize(0.0)?;
        Some(u * x[0] + v * x[1])
    };
    let mut dir1 = direction(first)?;
    let mut dir2 = direction(second)?;
    // The sign of d1 is arbitrary (LAPACK's); 2.4 allows any deterministic rule: the
    // largest-magnitude component is made positive.
    let largest_component = dir1.iamax();
    if dir1[largest_component] < 0.0 {
        dir1 = -dir1;
    }
    // Step 9: handedness.
    if dir1.cross(&dir2).dot(normal).atan2(dir1.dot(&dir2)) < 0.0 {
        dir2 = -dir2;
    }
    Some(PrincipalCurvatures {
        k1: eigen.eigenvalues[first],
        k2: eigen.eigenvalues[second],
        dir1,
        dir2,
        slope: [d, e],
        valid: true,
    })
}

fn is_finite(result: &PrincipalCurvatures) -> bool {
    [result.k1, result.k2, result.slope[0], result.slope[1]]
        .iter()
        .chain(result.dir1.iter())
        .chain(result.dir2.iter())
        .all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::CloudPoint;

    /// A 21 x 21 grid of points at 1 mm spacing with height `h(x, y)` along +z.
    fn grid(h: impl Fn(f64, f64) -> f64) -> PatchCloud {
        let mut points = Vec::new();
        for row in -10..=10 {
            for col in -10..=10 {
                let (x, y) = (0.001 * f64::from(col), -0.001 * f64::from(row));
                points.push(CloudPoint {
                    offset: Vec3::new(x, y, h(x, y)),
                    d_row: row,
                    d_col: col,
                    rho_px: f64::from(row * row + col * col).sqrt(),
                });
            }
        }
        PatchCloud::from_points(points)
    }

    #[test]
    fn an_exact_quadric_is_recovered() {
        // h = (k_x x^2 + k_y y^2) / 2 with k_x = -20, k_y = 10: k1 = 10 along y, k2 = -20
        // along x; D = E = 0, so d1 and d2 are exactly orthogonal.
        let c = principal_curvatures(
            &grid(|x, y| 0.5 * (-20.0 * x * x + 10.0 * y * y)),
            &Vec3::z(),
            30.0,
        );
        assert!(c.valid);
        assert!(
            (c.k1 - 10.0).abs() < 1e-6 && (c.k2 + 20.0).abs() < 1e-6,
            "{c:?}"
        );
        // The deterministic sign rule makes d1's largest component positive.
        assert!((c.dir1 - Vec3::y()).norm() < 1e-9, "{:?}", c.dir1);
        // Right-handed: n x d1 = z x y = -x.
        assert!((c.dir2 + Vec3::x()).norm() < 1e-9, "{:?}", c.dir2);
        assert!(c.slope[0].abs() < 1e-9 && c.slope[1].abs() < 1e-9);
    }

    #[test]
    fn monomials_are_indexed_by_their_exponents() {
        let (a, b) = (1.7, -0.3);
        let terms = monomials(a, b);
        for i in 0..=4 {
            for j in 0..=4 - i {
                let expected = a.powi(i as i32) * b.powi(j as i32);
                assert!(
                    (terms[monomial_index(i, j)] - expected).abs() < 1e-12,
                    "a^{i} b^{j}"
                );
            }
        }
    }

    #[test]
    fn degenerate_clouds_are_invalid() {
        // All points on the line y = 0: the b columns vanish, the matrix is singular.
        let line = PatchCloud::from_points(
            grid(|_, _| 0.0)
                .points()
                .iter()
                .copied()
                .filter(|p| p.d_row == 0)
                .collect(),
        );
        assert_eq!(
            principal_curvatures(&line, &Vec3::z(), 30.0),
            PrincipalCurvatures::invalid()
        );
        // Fewer points than unknowns.
        let few = PatchCloud::from_points(grid(|_, _| 0.0).points()[..5].to_vec());
        assert!(!principal_curvatures(&few, &Vec3::z(), 30.0).valid);
    }

    #[test]
    fn tangent_basis_is_right_handed_and_orthonormal() {
        for n in [
            Vec3::z(),
            Vec3::x(),
            Vec3::new(0.3, -0.4, 0.5).normalize(),
            Vec3::new(0.0, 1.0, 0.0),
        ] {
            let (u, v) = tangent_basis(&n);
            assert!(u.dot(&n).abs() < 1e-15 && v.dot(&n).abs() < 1e-15 && u.dot(&v).abs() < 1e-15);
            assert!((u.cross(&v) - n).norm() < 1e-15, "{n:?}");
        }
        // n_z = 0 takes Monty's fallback u = (0, 0, 1).
        assert_eq!(tangent_basis(&Vec3::x()).0, Vec3::z());
    }
}
