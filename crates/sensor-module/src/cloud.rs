//! The on-object point cloud of one patch, relative to the centre point (ALGORITHM.md
//! 2.1 back-projection, 2.3/2.4 `d_i = p_i - p_centre`).

use cmp_messages::Vec3;
use environment::CameraImage;
use nalgebra::Point3;

use crate::mask::ObjectMask;

/// One on-mask pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudPoint {
    /// `p_i - p_centre` in the body frame, metres.
    pub offset: Vec3,
    /// Row offset from the centre pixel.
    pub d_row: i32,
    /// Column offset from the centre pixel.
    pub d_col: i32,
    /// Pixel distance to the centre pixel.
    pub rho_px: f64,
}

/// The on-mask points of a patch, and its centre point.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchCloud {
    centre_in_body: Vec3,
    centre_on_mask: bool,
    points: Vec<CloudPoint>,
}

impl PatchCloud {
    /// Back-projects every on-mask pixel with the exact pixel-centre pinhole mapping
    /// (ALGORITHM.md 2.1 note: not Monty's `linspace`) and the mask's (clipped) depth. The
    /// centre pixel is `(height / 2, width / 2)` (ALGORITHM.md 2.2).
    pub fn new(image: &CameraImage, mask: &ObjectMask) -> Self {
        let (centre_row, centre_col) = (image.height / 2, image.width / 2);
        let centre_index = image.index(centre_row, centre_col);
        let centre_in_camera =
            image.point_in_camera(centre_row, centre_col, mask.depth_m[centre_index]);
        let body_from_camera = &image.body_from_camera;
        let centre_in_body = (body_from_camera * Point3::from(centre_in_camera)).coords;
        // The mapping is linear in depth, p_C = d (x_col, y_row, -1): the environment's
        // mapping at unit depth, once per column and row, instead of once per pixel.
        let x_of_col: Vec<f64> = (0..image.width)
            .map(|c| image.point_in_camera(0, c, 1.0).x)
            .collect();
        let y_of_row: Vec<f64> = (0..image.height)
            .map(|r| image.point_in_camera(r, 0, 1.0).y)
            .collect();
        let body_from_camera_rotation = body_from_camera.rotation.to_rotation_matrix();
        let mut points = Vec::with_capacity(mask.count());
        for (row, &y) in y_of_row.iter().enumerate() {
            for (col, &x) in x_of_col.iter().enumerate() {
                let index = image.index(row, col);
                if !mask.mask[index] {
                    continue;
                }
                let d = mask.depth_m[index];
                let point_in_camera = Vec3::new(x * d, y * d, -d);
                let d_row = row as i32 - centre_row as i32;
                let d_col = col as i32 - centre_col as i32;
                points.push(CloudPoint {
                    // Differences in the camera frame, then rotated: the same d_i as in B,
                    // without subtracting two body-frame positions.
                    offset: body_from_camera_rotation * (point_in_camera - centre_in_camera),
                    d_row,
                    d_col,
                    rho_px: f64::from(d_row * d_row + d_col * d_col).sqrt(),
                });
            }
        }
        Self {
            centre_in_body,
            centre_on_mask: mask.mask[centre_index],
            points,
        }
    }

    /// The centre pixel's point in B (the percept's location), on the object or not.
    pub fn centre_in_body(&self) -> Vec3 {
        self.centre_in_body
    }

    /// Whether the centre pixel is on the mask.
    pub fn centre_on_mask(&self) -> bool {
        self.centre_on_mask
    }

    /// The on-mask points in row-major pixel order.
    pub fn points(&self) -> &[CloudPoint] {
        &self.points
    }

    /// A cloud from explicit points, for unit tests of the fits.
    #[cfg(test)]
    pub(crate) fn from_points(points: Vec<CloudPoint>) -> Self {
        Self {
            centre_in_body: Vec3::zeros(),
            centre_on_mask: true,
            points,
        }
    }
}
