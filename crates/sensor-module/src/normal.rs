//! The surface normal by total least squares (ALGORITHM.md 2.3).

use cmp_messages::Vec3;
use nalgebra::{Matrix3, SymmetricEigen};

use crate::cloud::PatchCloud;

/// The surface normal at the patch centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceNormal {
    /// Unit normal in the body frame, pointing towards the sensor; `(0, 0, 1)` when
    /// invalid (Monty's default, which the surface policy still reads).
    pub normal: Vec3,
    /// Whether the fit had a centre on the object and enough neighbours.
    pub valid: bool,
}

impl SurfaceNormal {
    /// Monty's invalid default: `n = (0, 0, 1)` in B.
    pub fn invalid() -> Self {
        Self {
            normal: Vec3::z(),
            valid: false,
        }
    }
}

/// The fewest neighbours for a defined plane. ALGORITHM.md 2.3 allows rejecting N < 3
/// (Monty itself only fails on a LinAlgError).
const MIN_NEIGHBOURS: usize = 3;

/// ALGORITHM.md 2.3: the TLS normal over on-mask pixels within `radius_px` of the centre,
/// with Monty's matrix `M = (1/N) sum d d^T - m m^T`, `m = (1/N^2) sum d`, oriented so
/// that `n . z_C >= 0`.
pub fn surface_normal(cloud: &PatchCloud, radius_px: f64, camera_backward: &Vec3) -> SurfaceNormal {
    surface_normal_counted(cloud, radius_px, camera_backward).0
}

/// [`surface_normal`], the number of points it summed (0 when the centre is off the
/// mask) and whether it decomposed their moment matrix, for the operation count.
pub(crate) fn surface_normal_counted(
    cloud: &PatchCloud,
    radius_px: f64,
    camera_backward: &Vec3,
) -> (SurfaceNormal, usize, bool) {
    if !cloud.centre_on_mask() {
        return (SurfaceNormal::invalid(), 0, false);
    }
    let mut second_moment = Matrix3::zeros();
    let mut sum = Vec3::zeros();
    let mut n = 0usize;
    for point in cloud.points().iter().filter(|p| p.rho_px <= radius_px) {
        second_moment.ger(1.0, &point.offset, &point.offset, 1.0);
        sum += point.offset;
        n += 1;
    }
    if n < MIN_NEIGHBOURS {
        return (SurfaceNormal::invalid(), n, false);
    }
    let summed = n;
    let n = n as f64;
    // ALGORITHM.md 2.3 step 3: Monty divides the mean by N twice; reproduced exactly, so
    // the plane is pulled through the centre point.
    let m = sum / (n * n);
    let moment = second_moment / n - m * m.transpose();
    let eigen = SymmetricEigen::new(moment);
    // Step 4: the smallest eigenvalue, first index on ties.
    let smallest = (1..3).fold(0, |best, i| {
        if eigen.eigenvalues[i] < eigen.eigenvalues[best] {
            i
        } else {
            best
        }
    });
    let mut normal = eigen.eigenvectors.column(smallest).into_owned();
    // Step 5: point out of the surface, towards the sensor.
    if normal.dot(camera_backward) < 0.0 {
        normal = -normal;
    }
    let normal = match normal.try_normalize(0.0) {
        Some(normal) if normal.iter().all(|v| v.is_finite()) => SurfaceNormal {
            normal,
            valid: true,
        },
        _ => SurfaceNormal::invalid(),
    };
    (normal, summed, true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::CloudPoint;
    use cmp_messages::geometry::angle_between;

    /// Points of the curve z = 5 x^2 for x in [0, 0.1] (the centre at one end, as at a
    /// mask edge), extruded along y.
    fn edge_cloud() -> PatchCloud {
        let mut points = Vec::new();
        for i in 0..=10 {
            for j in -2..=2 {
                let (x, y) = (0.01 * f64::from(i), 0.01 * f64::from(j));
                points.push(CloudPoint {
                    offset: Vec3::new(x, y, 5.0 * x * x),
                    d_row: j,
                    d_col: i,
                    rho_px: f64::from(i * i + j * j).sqrt(),
                });
            }
        }
        PatchCloud::from_points(points)
    }

    fn smallest_eigenvector(m: Matrix3<f64>) -> Vec3 {
        let eigen = SymmetricEigen::new(m);
        eigen
            .eigenvectors
            .column(eigen.eigenvalues.imin())
            .into_owned()
    }

    #[test]
    fn reproduces_montys_doubly_divided_mean() {
        let cloud = edge_cloud();
        let offsets: Vec<Vec3> = cloud.points().iter().map(|p| p.offset).collect();
        let n = offsets.len() as f64;
        let sum: Vec3 = offsets.iter().sum();
        let second: Matrix3<f64> = offsets
            .iter()
            .map(|d| d * d.transpose())
            .sum::<Matrix3<f64>>()
            / n;
        let monty = smallest_eigenvector(second - (sum / (n * n)) * (sum / (n * n)).transpose());
        let mean = sum / n;
        let centred = smallest_eigenvector(second - mean * mean.transpose());
        let result = surface_normal(&cloud, 100.0, &Vec3::z());
        assert!(result.valid);
        assert!(result.normal.z > 0.0, "oriented towards +z");
        assert!(angle_between(&result.normal, &monty.map(|c| c * monty.z.signum())) < 1e-9);
        // The two matrices really differ here, so the test tells them apart.
        assert!(
            angle_between(&monty, &centred).min(angle_between(&monty, &-centred))
                > 2.0_f64.to_radians()
        );
    }

    #[test]
    fn an_off_mask_centre_or_too_few_neighbours_is_invalid() {
        let points = edge_cloud().points()[..2].to_vec();
        assert_eq!(
            surface_normal(&PatchCloud::from_points(points), 100.0, &Vec3::z()),
            SurfaceNormal::invalid()
        );
        // Only the centre pixel lies within a radius of 0.5 px.
        assert!(!surface_normal(&edge_cloud(), 0.5, &Vec3::z()).valid);
    }
}
