//! Rotation and frame math shared by every module (ALGORITHM.md section 0).
//!
//! Conventions: matrices act on column vectors (`v' = R v`); a transform named
//! `a_from_b` maps b-coordinates to a-coordinates; quaternions at the API edges are
//! scalar-first `[w, x, y, z]`; angles are radians inside the code and degrees only in
//! the `*_deg` functions and constants.

use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// A 3-vector in metres (or a unit direction).
pub type Vec3 = Vector3<f64>;
/// A general 3x3 matrix.
pub type Mat3 = Matrix3<f64>;
/// A proper rotation matrix.
pub type Rot3 = Rotation3<f64>;
/// A unit quaternion.
pub type Quat = UnitQuaternion<f64>;
/// A rigid transform `a_from_b`: `x_a = R_ab x_b + t_ab`.
pub type Transform = Isometry3<f64>;

/// Builds a transform from a rotation and a translation.
pub fn transform(rotation: Rot3, translation: Vec3) -> Transform {
    Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// Quaternion from scalar-first components `[w, x, y, z]`, normalised.
pub fn quat_from_wxyz(wxyz: [f64; 4]) -> Quat {
    UnitQuaternion::from_quaternion(Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]))
}

/// Scalar-first components `[w, x, y, z]` of a quaternion.
pub fn quat_to_wxyz(q: &Quat) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// Elementary rotation about x by `angle_rad`.
pub fn rot_x(angle_rad: f64) -> Rot3 {
    Rotation3::from_axis_angle(&Vector3::x_axis(), angle_rad)
}

/// Elementary rotation about y by `angle_rad`.
pub fn rot_y(angle_rad: f64) -> Rot3 {
    Rotation3::from_axis_angle(&Vector3::y_axis(), angle_rad)
}

/// Elementary rotation about z by `angle_rad`.
pub fn rot_z(angle_rad: f64) -> Rot3 {
    Rotation3::from_axis_angle(&Vector3::z_axis(), angle_rad)
}

/// SciPy's `Rotation.from_euler("xyz", angles, degrees=True)`: **extrinsic** x, then the
/// fixed y, then the fixed z, i.e. `R = Rz(c) * Ry(b) * Rx(a)` (ALGORITHM.md section 0).
pub fn from_euler_xyz_deg(angles_deg: [f64; 3]) -> Rot3 {
    let [a, b, c] = angles_deg.map(f64::to_radians);
    rot_z(c) * rot_y(b) * rot_x(a)
}

/// SciPy's `as_euler("xyz", degrees=True)`: the inverse of [`from_euler_xyz_deg`], with
/// the middle angle in [-90, 90] and the others in (-180, 180]. In gimbal lock
/// (|b| = 90) the third angle `c` is set to 0, as SciPy does.
pub fn to_euler_xyz_deg(rotation: &Rot3) -> [f64; 3] {
    let m = rotation.matrix();
    // R = Rz(c) Ry(b) Rx(a): R[2,0] = -sin b, R[2,1] = cos b sin a, R[2,2] = cos b cos a,
    // R[1,0] = sin c cos b, R[0,0] = cos c cos b.
    let sin_b = (-m[(2, 0)]).clamp(-1.0, 1.0);
    let b = sin_b.asin();
    let cos_b = b.cos();
    let (a, c) = if cos_b > 1e-9 {
        (m[(2, 1)].atan2(m[(2, 2)]), m[(1, 0)].atan2(m[(0, 0)]))
    } else {
        // Gimbal lock: only a -/+ c is determined; put it all into a.
        // With c = 0: b = +90 gives R[0,1] = sin a, R[1,1] = cos a; b = -90 gives
        // R[0,1] = -sin a, R[1,1] = cos a.
        let a = if sin_b > 0.0 {
            m[(0, 1)].atan2(m[(1, 1)])
        } else {
            (-m[(0, 1)]).atan2(m[(1, 1)])
        };
        (a, 0.0)
    };
    [a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

/// The rotation SciPy 1.10's `Rotation.from_matrix(m).as_matrix()` makes of a nearly
/// orthonormal matrix `m` (the version Monty's environment resolves to): Markley's
/// quaternion from the largest of the diagonal and the trace, normalised, then turned
/// back into a matrix with SciPy's formula, operation for operation. For an exact
/// rotation it returns the same rotation up to rounding. Monty forms the MLH rotation
/// this way before its pose test and the reported pose (ALGORITHM.md 4.4).
pub fn orthonormalised_like_scipy(m: &Mat3) -> Rot3 {
    let trace = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let decision = [m[(0, 0)], m[(1, 1)], m[(2, 2)], trace];
    // numpy's argmax: the first maximum.
    let choice = (1..4).fold(0, |best, c| {
        if decision[c] > decision[best] {
            c
        } else {
            best
        }
    });
    // Scalar-last [x, y, z, w], as SciPy stores it.
    let mut q = [0.0; 4];
    if choice == 3 {
        q[0] = m[(2, 1)] - m[(1, 2)];
        q[1] = m[(0, 2)] - m[(2, 0)];
        q[2] = m[(1, 0)] - m[(0, 1)];
        q[3] = 1.0 + trace;
    } else {
        let i = choice;
        let j = (i + 1) % 3;
        let k = (j + 1) % 3;
        q[i] = 1.0 - trace + 2.0 * m[(i, i)];
        q[j] = m[(j, i)] + m[(i, j)];
        q[k] = m[(k, i)] + m[(i, k)];
        q[3] = m[(k, j)] - m[(j, k)];
    }
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let [x, y, z, w] = q.map(|c| c / norm);
    let (x2, y2, z2, w2) = (x * x, y * y, z * z, w * w);
    let (xy, zw, xz, yw, yz, xw) = (x * y, z * w, x * z, y * w, y * z, x * w);
    Rot3::from_matrix_unchecked(Mat3::new(
        x2 - y2 - z2 + w2,
        2.0 * (xy - zw),
        2.0 * (xz + yw),
        2.0 * (xy + zw),
        -x2 + y2 - z2 + w2,
        2.0 * (yz - xw),
        2.0 * (xz - yw),
        2.0 * (yz + xw),
        -x2 - y2 + z2 + w2,
    ))
}

/// Geodesic distance between two rotations: the angle of `a * b^-1`, in [0, pi].
pub fn geodesic_angle(a: &Rot3, b: &Rot3) -> f64 {
    let qa = UnitQuaternion::from_rotation_matrix(a);
    let qb = UnitQuaternion::from_rotation_matrix(b);
    geodesic_angle_quat(&qa, &qb)
}

/// Geodesic distance between two unit quaternions, robust near 0 and pi.
pub fn geodesic_angle_quat(a: &Quat, b: &Quat) -> f64 {
    let d = a * b.inverse();
    let xyz = (d.i * d.i + d.j * d.j + d.k * d.k).sqrt();
    2.0 * xyz.atan2(d.w.abs())
}

/// The smallest geodesic distance from `rotation` to any member of `set`
/// (the error against a symmetric set of poses). `None` for an empty set.
pub fn min_geodesic_angle(rotation: &Rot3, set: &[Rot3]) -> Option<f64> {
    set.iter()
        .map(|r| geodesic_angle(rotation, r))
        .min_by(f64::total_cmp)
}

/// Angle between two vectors in [0, pi]; 0 when either is zero.
pub fn angle_between(a: &Vec3, b: &Vec3) -> f64 {
    let na = a.norm();
    let nb = b.norm();
    if na == 0.0 || nb == 0.0 {
        return 0.0;
    }
    (a.dot(b) / (na * nb)).clamp(-1.0, 1.0).acos()
}

/// A rotation drawn uniformly from SO(3) (Shoemake's method; seeded by `rng`).
pub fn sample_uniform_rotation<R: Rng + ?Sized>(rng: &mut R) -> Rot3 {
    let u1: f64 = rng.gen();
    let u2: f64 = rng.gen::<f64>() * std::f64::consts::TAU;
    let u3: f64 = rng.gen::<f64>() * std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let q = Quaternion::new(b * u3.cos(), a * u2.sin(), a * u2.cos(), b * u3.sin());
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

/// Monty's random rotation (ALGORITHM.md 8.2): each Euler "xyz" angle drawn independently
/// from U[0, 360) degrees. Not uniform on SO(3).
pub fn sample_uniform_euler_xyz_deg<R: Rng + ?Sized>(rng: &mut R) -> [f64; 3] {
    [0, 1, 2].map(|_| rng.gen::<f64>() * 360.0)
}

/// The 14 training rotations of ALGORITHM.md 8.1 (6 cube faces, then 8 corners),
/// Euler "xyz" degrees, in Monty's order.
pub const TRAINING_ROTATIONS_EULER_XYZ_DEG: [[f64; 3]; 14] = [
    [0.0, 0.0, 0.0],
    [0.0, 90.0, 0.0],
    [0.0, 180.0, 0.0],
    [0.0, 270.0, 0.0],
    [90.0, 0.0, 0.0],
    [90.0, 180.0, 0.0],
    [35.0, 45.0, 0.0],
    [325.0, 45.0, 0.0],
    [35.0, 315.0, 0.0],
    [325.0, 315.0, 0.0],
    [35.0, 135.0, 0.0],
    [325.0, 135.0, 0.0],
    [35.0, 225.0, 0.0],
    [325.0, 225.0, 0.0],
];

/// The paper's few-shot training rotations (`TRAIN_ROTATIONS_32`, ALGORITHM.md 8.1): the
/// 14 of [`TRAINING_ROTATIONS_EULER_XYZ_DEG`] in order, then 18 more. Epoch `e` of the
/// few-shot pretraining shows every object at rotation `e`.
pub const TRAINING_ROTATIONS_32_EULER_XYZ_DEG: [[f64; 3]; 32] = {
    let mut all = [[0.0; 3]; 32];
    let mut i = 0;
    while i < 14 {
        all[i] = TRAINING_ROTATIONS_EULER_XYZ_DEG[i];
        i += 1;
    }
    let more: [[f64; 3]; 18] = [
        [305.0, 143.0, 316.0],
        [63.0, 302.0, 307.0],
        [286.0, 207.0, 136.0],
        [164.0, 2.0, 181.0],
        [276.0, 68.0, 121.0],
        [114.0, 88.0, 272.0],
        [152.0, 206.0, 301.0],
        [242.0, 226.0, 282.0],
        [235.0, 321.0, 32.0],
        [33.0, 243.0, 166.0],
        [65.0, 298.0, 9.0],
        [185.0, 14.0, 224.0],
        [259.0, 249.0, 53.0],
        [113.0, 8.0, 73.0],
        [20.0, 158.0, 74.0],
        [289.0, 327.0, 94.0],
        [148.0, 181.0, 282.0],
        [240.0, 143.0, 10.0],
    ];
    while i < 32 {
        all[i] = more[i - 14];
        i += 1;
    }
    all
};

/// The paper's 5 novel evaluation rotations (`RANDOM_ROTATIONS_5`, ALGORITHM.md 8.1).
pub const EVALUATION_ROTATIONS_5_EULER_XYZ_DEG: [[f64; 3]; 5] = [
    [19.0, 339.0, 301.0],
    [196.0, 326.0, 225.0],
    [68.0, 100.0, 252.0],
    [256.0, 284.0, 218.0],
    [259.0, 193.0, 172.0],
];

/// Pose vectors: a 3x3 array whose **rows** are the surface normal `n` and the principal
/// curvature directions `d1`, `d2`, all in the body frame (ALGORITHM.md section 0).
/// `P = R_BS^T`; rotating all rows by `Q` gives `P Q^T`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "[[f64; 3]; 3]", into = "[[f64; 3]; 3]")]
pub struct PoseVectors {
    /// Row 0: the surface normal, pointing out of the surface.
    pub normal: Vec3,
    /// Row 1: the direction of the algebraically larger curvature `k1`.
    pub dir1: Vec3,
    /// Row 2: the direction of `k2`, flipped so that `(n, d1, d2)` is right-handed.
    pub dir2: Vec3,
}

impl PoseVectors {
    /// Pose vectors from three row vectors.
    pub fn new(normal: Vec3, dir1: Vec3, dir2: Vec3) -> Self {
        Self { normal, dir1, dir2 }
    }

    /// The frame of a rotation `body_from_surface`: its columns become the rows.
    pub fn from_body_from_surface(body_from_surface: &Rot3) -> Self {
        let m = body_from_surface.matrix();
        Self::new(
            m.column(0).into_owned(),
            m.column(1).into_owned(),
            m.column(2).into_owned(),
        )
    }

    /// The matrix `P` with rows `n`, `d1`, `d2`.
    pub fn as_matrix(&self) -> Mat3 {
        Matrix3::from_rows(&[
            self.normal.transpose(),
            self.dir1.transpose(),
            self.dir2.transpose(),
        ])
    }

    /// Pose vectors from the rows of `P`.
    pub fn from_matrix(p: &Mat3) -> Self {
        Self::new(
            p.row(0).transpose(),
            p.row(1).transpose(),
            p.row(2).transpose(),
        )
    }

    /// The proper rotation `body_from_surface` with columns `(n, d1, n x d1)`, after
    /// normalising `n` and making `d1` exactly perpendicular to it (ALGORITHM.md
    /// section 0: Monty's `d1`, `d2` may be slightly non-orthogonal). `None` when `n` or
    /// `d1` is degenerate.
    pub fn body_from_surface(&self) -> Option<Rot3> {
        let n = self.normal.try_normalize(1e-12)?;
        let d1 = (self.dir1 - n * n.dot(&self.dir1)).try_normalize(1e-12)?;
        let d2 = n.cross(&d1);
        Some(Rot3::from_matrix_unchecked(Matrix3::from_columns(&[
            n, d1, d2,
        ])))
    }

    /// Every row rotated by `rotation`: `P' = P Q^T`.
    pub fn rotated(&self, rotation: &Rot3) -> Self {
        Self::new(
            rotation * self.normal,
            rotation * self.dir1,
            rotation * self.dir2,
        )
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.normal
            .iter()
            .chain(self.dir1.iter())
            .chain(self.dir2.iter())
            .all(|v| v.is_finite())
    }
}

impl From<[[f64; 3]; 3]> for PoseVectors {
    fn from(rows: [[f64; 3]; 3]) -> Self {
        Self::new(rows[0].into(), rows[1].into(), rows[2].into())
    }
}

impl From<PoseVectors> for [[f64; 3]; 3] {
    fn from(p: PoseVectors) -> Self {
        [p.normal.into(), p.dir1.into(), p.dir2.into()]
    }
}

// The test vectors are SciPy's printed values (6 decimals), not approximations of
// constants.
#[allow(clippy::approx_constant)]
#[cfg(test)]
mod tests {
    use super::*;

    /// SciPy 1.10.1's `Rotation.from_matrix(m).as_matrix()` of slightly non-orthogonal
    /// matrices, one per branch of Markley's decision (trace, then diagonal 1, 0, 2;
    /// reference values printed by SciPy 1.10.1), and exact rotations kept within
    /// rounding.
    #[test]
    fn orthonormalised_like_scipy_matches_scipy() {
        let cases: [([f64; 9], [f64; 9]); 4] = [
            (
                [0.99, 0.05, 0.0, -0.04, 1.01, 0.02, 0.0, -0.03, 0.98],
                [
                    0.9989779824616742,
                    0.04519588669484574,
                    0.0005677875212920319,
                    -0.04519588669484574,
                    0.9986625449498453,
                    0.02510882594158097,
                    0.0005677875212920319,
                    -0.02510882594158097,
                    0.999684562488171,
                ],
            ),
            (
                [-0.98, 0.1, 0.02, 0.12, 0.97, 0.05, 0.01, 0.04, -0.99],
                [
                    -0.9937741492407028,
                    0.11115390046340867,
                    0.00759938896804919,
                    0.11138496296581557,
                    0.992747204785561,
                    0.04523690324899552,
                    -0.002516013915097367,
                    0.0458017226993235,
                    -0.9989473819334795,
                ],
            ),
            (
                [0.97, 0.1, 0.05, 0.08, -0.96, 0.2, 0.02, -0.22, -0.98],
                [
                    0.9951876556270883,
                    0.09459546633294197,
                    0.02555832225935053,
                    0.08700925053864711,
                    -0.9730611928937284,
                    0.21349778735372668,
                    0.045065734301823014,
                    -0.21024655201331457,
                    -0.9766091679675909,
                ],
            ),
            (
                [-0.96, 0.2, 0.05, -0.22, -0.97, 0.03, 0.04, 0.05, 1.01],
                [
                    -0.976518502020427,
                    0.21152438830379588,
                    0.040853988354704246,
                    -0.20969168602246335,
                    -0.9767348627064176,
                    0.044926660090998764,
                    0.049406599000922716,
                    0.035304973114003,
                    0.9981545706194915,
                ],
            ),
        ];
        for (input, scipy) in cases {
            let got = orthonormalised_like_scipy(&Mat3::from_row_slice(&input));
            let want = Mat3::from_row_slice(&scipy);
            assert!(
                (got.matrix() - want).abs().max() < 4e-16,
                "{input:?}: {got}"
            );
        }
        for angles in [
            [10.0, 20.0, 30.0],
            [170.0, 5.0, -60.0],
            [0.0, 179.0, 0.0],
            [90.0, 90.0, 90.0],
            [180.0, 0.0, 0.0],
            [0.0, 0.0, 180.0],
        ] {
            let exact = from_euler_xyz_deg(angles);
            let got = orthonormalised_like_scipy(exact.matrix());
            assert!((got.matrix() - exact.matrix()).norm() < 1e-14, "{angles:?}");
        }
    }
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn check_quat(euler: [f64; 3], wxyz: [f64; 4]) {
        let q = UnitQuaternion::from_rotation_matrix(&from_euler_xyz_deg(euler));
        let expected = quat_from_wxyz(wxyz);
        assert!(
            geodesic_angle_quat(&q, &expected) < 1e-5,
            "{euler:?}: got {:?}, expected {wxyz:?}",
            quat_to_wxyz(&q)
        );
    }

    #[test]
    fn euler_matches_scipy_test_values() {
        // ALGORITHM.md section 0 and 8.1 test vectors (SciPy 1.17).
        check_quat([90.0, 0.0, 0.0], [0.707107, 0.707107, 0.0, 0.0]);
        check_quat([0.0, 90.0, 0.0], [0.707107, 0.0, 0.707107, 0.0]);
        check_quat([90.0, 90.0, 0.0], [0.5, 0.5, 0.5, -0.5]);
        check_quat([30.0, 45.0, 60.0], [0.822363, 0.022260, 0.439680, 0.360423]);
        check_quat(
            [19.0, 339.0, 301.0],
            [0.858856, 0.052738, -0.236347, -0.451360],
        );
        check_quat(
            [196.0, 326.0, 225.0],
            [0.216555, 0.399993, -0.859341, 0.233758],
        );
        check_quat(
            [68.0, 100.0, 252.0],
            [0.033328, -0.725065, -0.082496, 0.682909],
        );
        check_quat(
            [256.0, 284.0, 218.0],
            [0.300768, 0.560554, -0.463727, 0.616665],
        );
        check_quat(
            [259.0, 193.0, 172.0],
            [0.769820, 0.624357, -0.131223, 0.018351],
        );
    }

    #[test]
    fn euler_matrix_by_hand() {
        // (90, 90, 0): Rx(90) first, then Ry(90) about the fixed y.
        // Rx(90) = [[1,0,0],[0,0,-1],[0,1,0]], Ry(90) = [[0,0,1],[0,1,0],[-1,0,0]];
        // Ry*Rx = [[0,1,0],[0,0,-1],[-1,0,0]].
        let r = from_euler_xyz_deg([90.0, 90.0, 0.0]);
        let expected = Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, -1.0, -1.0, 0.0, 0.0);
        assert_relative_eq!(*r.matrix(), expected, epsilon = 1e-12);
        let r = from_euler_xyz_deg([30.0, 45.0, 60.0]);
        let expected = Matrix3::new(
            0.353553, -0.573223, 0.739199, 0.612372, 0.739199, 0.280330, -0.707107, 0.353553,
            0.612372,
        );
        assert_relative_eq!(*r.matrix(), expected, epsilon = 1e-6);
    }

    #[test]
    fn as_euler_canonical_range() {
        let e = to_euler_xyz_deg(&from_euler_xyz_deg([200.0, 100.0, -30.0]));
        assert_relative_eq!(e[0], 20.0, epsilon = 1e-9);
        assert_relative_eq!(e[1], 80.0, epsilon = 1e-9);
        assert_relative_eq!(e[2], 150.0, epsilon = 1e-9);
    }

    #[test]
    fn gimbal_lock_round_trips_the_rotation() {
        for e in [[30.0, 90.0, 20.0], [-40.0, -90.0, 10.0]] {
            let r = from_euler_xyz_deg(e);
            let back = to_euler_xyz_deg(&r);
            assert_eq!(back[2], 0.0);
            assert!(geodesic_angle(&r, &from_euler_xyz_deg(back)) < 1e-6);
        }
    }

    #[test]
    fn named_rotation_lists() {
        assert_eq!(TRAINING_ROTATIONS_EULER_XYZ_DEG.len(), 14);
        assert_eq!(TRAINING_ROTATIONS_EULER_XYZ_DEG[6], [35.0, 45.0, 0.0]);
        assert_eq!(EVALUATION_ROTATIONS_5_EULER_XYZ_DEG.len(), 5);
        let all = TRAINING_ROTATIONS_32_EULER_XYZ_DEG;
        assert_eq!(all[..14], TRAINING_ROTATIONS_EULER_XYZ_DEG);
        assert_eq!(all[14], [305.0, 143.0, 316.0]);
        assert_eq!(all[22], [235.0, 321.0, 32.0]);
        assert_eq!(all[31], [240.0, 143.0, 10.0]);
    }

    #[test]
    fn euler_sampling_is_per_angle_uniform_and_seeded() {
        use rand::SeedableRng;
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let draws: Vec<[f64; 3]> = (0..4000)
            .map(|_| sample_uniform_euler_xyz_deg(&mut a))
            .collect();
        assert_eq!(draws[17], sample_uniform_euler_xyz_deg_nth(&mut b, 17));
        for axis in 0..3 {
            let mean = draws.iter().map(|d| d[axis]).sum::<f64>() / draws.len() as f64;
            assert!((mean - 180.0).abs() < 6.0, "axis {axis} mean {mean}");
            assert!(draws.iter().all(|d| (0.0..360.0).contains(&d[axis])));
        }
    }

    fn sample_uniform_euler_xyz_deg_nth(rng: &mut rand_chacha::ChaCha8Rng, n: usize) -> [f64; 3] {
        for _ in 0..n {
            sample_uniform_euler_xyz_deg(rng);
        }
        sample_uniform_euler_xyz_deg(rng)
    }

    #[test]
    fn uniform_so3_has_the_haar_angle_distribution() {
        // Under the Haar measure the rotation angle has density (1 - cos t) / pi, so
        // E[cos t] = -1/2 and P(t < pi/2) = (pi/2 - 1) / pi = 0.1817.
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 20000;
        let angles: Vec<f64> = (0..n)
            .map(|_| sample_uniform_rotation(&mut rng).angle())
            .collect();
        let mean_cos = angles.iter().map(|t| t.cos()).sum::<f64>() / n as f64;
        let below = angles
            .iter()
            .filter(|t| **t < std::f64::consts::FRAC_PI_2)
            .count() as f64
            / n as f64;
        assert!((mean_cos + 0.5).abs() < 0.02, "mean cos {mean_cos}");
        assert!(
            (below - 0.1817).abs() < 0.01,
            "fraction below 90 deg {below}"
        );
    }

    fn arb_euler() -> impl Strategy<Value = [f64; 3]> {
        [-360.0..360.0f64, -360.0..360.0f64, -360.0..360.0f64]
    }

    fn arb_rot() -> impl Strategy<Value = Rot3> {
        arb_euler().prop_map(from_euler_xyz_deg)
    }

    proptest! {
        // A fixed seed: every run (and CI) checks the same cases.
        #![proptest_config(proptest::test_runner::Config {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x0000_9e03),
            failure_persistence: None,
            ..proptest::test_runner::Config::default()
        })]
        #[test]
        fn rotation_matrices_are_proper(r in arb_rot()) {
            let m = r.matrix();
            prop_assert!((m.transpose() * m - Mat3::identity()).norm() < 1e-12);
            prop_assert!((m.determinant() - 1.0).abs() < 1e-12);
        }

        #[test]
        fn matrix_quaternion_euler_round_trips(r in arb_rot()) {
            let q = UnitQuaternion::from_rotation_matrix(&r);
            let back = q.to_rotation_matrix();
            prop_assert!((back.matrix() - r.matrix()).norm() < 1e-9);
            let q2 = quat_from_wxyz(quat_to_wxyz(&q));
            prop_assert!(geodesic_angle_quat(&q, &q2) < 1e-9);
            let e = to_euler_xyz_deg(&r);
            prop_assert!((-90.0..=90.0).contains(&e[1]));
            prop_assert!(geodesic_angle(&r, &from_euler_xyz_deg(e)) < 1e-6);
        }

        #[test]
        fn geodesic_is_a_symmetric_bounded_distance(a in arb_rot(), b in arb_rot()) {
            let d = geodesic_angle(&a, &b);
            prop_assert!((d - geodesic_angle(&b, &a)).abs() < 1e-9);
            prop_assert!((0.0..=std::f64::consts::PI + 1e-12).contains(&d));
            prop_assert!(geodesic_angle(&a, &a) < 1e-7);
            // Zero only for equal rotations.
            let diff = (a.matrix() - b.matrix()).norm();
            prop_assert!(d > 1e-6 || diff < 1e-5);
            // Matches the trace formula of ALGORITHM.md section 0.
            let tr = (a.matrix() * b.matrix().transpose()).trace();
            let d_trace = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
            prop_assert!((d - d_trace).abs() < 1e-5);
        }

        #[test]
        fn composition_is_associative(a in arb_rot(), b in arb_rot(), c in arb_rot()) {
            prop_assert!(((a * b) * c).matrix().relative_eq((a * (b * c)).matrix(), 1e-12, 1e-12));
        }

        #[test]
        fn transforms_compose_by_frame_names(
            ea in arb_euler(), eb in arb_euler(),
            ta in proptest::array::uniform3(-1.0..1.0f64), tb in proptest::array::uniform3(-1.0..1.0f64),
            p in proptest::array::uniform3(-1.0..1.0f64),
        ) {
            let a_from_b = transform(from_euler_xyz_deg(ea), ta.into());
            let b_from_c = transform(from_euler_xyz_deg(eb), tb.into());
            let a_from_c = a_from_b * b_from_c;
            let point_in_c = nalgebra::Point3::from(Vec3::from(p));
            let via_b = a_from_b * (b_from_c * point_in_c);
            prop_assert!((a_from_c * point_in_c - via_b).norm() < 1e-12);
            // Explicit formula: R_ac = R_ab R_bc, t_ac = R_ab t_bc + t_ab.
            let t_ac = a_from_b.rotation * b_from_c.translation.vector + a_from_b.translation.vector;
            prop_assert!((a_from_c.translation.vector - t_ac).norm() < 1e-12);
            let inv = a_from_b.inverse();
            prop_assert!(((inv * a_from_b) * point_in_c - point_in_c).norm() < 1e-12);
        }

        #[test]
        fn pose_vector_frames_are_orthonormal_and_right_handed(r in arb_rot()) {
            let p = PoseVectors::from_body_from_surface(&r);
            let m = p.as_matrix();
            prop_assert!((m * m.transpose() - Mat3::identity()).norm() < 1e-12);
            prop_assert!((p.normal.cross(&p.dir1) - p.dir2).norm() < 1e-12);
            let back = p.body_from_surface().unwrap();
            prop_assert!((back.matrix() - r.matrix()).norm() < 1e-9);
            // P = R_BS^T.
            prop_assert!((m - r.matrix().transpose()).norm() < 1e-12);
        }

        #[test]
        fn rotating_pose_vectors_is_p_times_q_transpose(a in arb_rot(), q in arb_rot()) {
            let p = PoseVectors::from_body_from_surface(&a);
            let rotated = p.rotated(&q).as_matrix();
            prop_assert!((rotated - p.as_matrix() * q.matrix().transpose()).norm() < 1e-12);
        }
    }
}
