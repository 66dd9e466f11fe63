//! One patch's raw percept (ALGORITHM.md 2.2-2.5) and the noise-free State built from it.

use cmp_messages::{Features, MorphologicalFeatures, PoseVectors, SenderType, State, Vec3};
use environment::CameraImage;

use crate::cloud::PatchCloud;
use crate::colour::rgb_to_hsv;
use crate::config::{FeatureName, SensorModuleConfig};
use crate::curvature::{principal_curvatures_counted, PrincipalCurvatures};
use crate::mask::ObjectMask;
use crate::normal::{surface_normal_counted, SurfaceNormal};

/// Everything extracted from one patch, before noise and the filter. The surface policy
/// reads this (raw `k1`, `k2`, depths) rather than the noisy State.
#[derive(Debug, Clone, PartialEq)]
pub struct Percept {
    /// The centre pixel's point in B, on the object or not (ALGORITHM.md 2.2).
    pub location: Vec3,
    /// Whether the centre pixel is on the object mask.
    pub on_object: bool,
    /// Fraction of the patch on the mask.
    pub object_coverage: f64,
    /// `(min_depth, mean_depth)` over on-mask pixels, metres; `None` for an empty mask.
    pub min_mean_depth_m: Option<(f64, f64)>,
    /// The surface features, present iff they were extracted: the centre is on the
    /// object, or a surface-agent patch has any coverage (ALGORITHM.md 2.2).
    pub surface: Option<SurfaceFeatures>,
    /// How much arithmetic the extraction did, for the operation count (8.10).
    pub work: ExtractionWork,
}

/// The sizes the extraction's arithmetic depends on ([`crate::flops`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExtractionWork {
    /// Pixels of the patch.
    pub pixels: usize,
    /// Patch width, pixels.
    pub width: usize,
    /// On-mask pixels back-projected.
    pub cloud_points: usize,
    /// Points summed by the normal fit (0 without one).
    pub normal_points: usize,
    /// Whether the normal fit decomposed its moment matrix.
    pub normal_decomposed: bool,
    /// What the curvature fit computed.
    pub fit: crate::curvature::FitWork,
}

impl Percept {
    /// What the motor policies read of this percept (a CMP message, so that they need
    /// not know the sensor module's types).
    pub fn reading(&self) -> cmp_messages::PatchReading {
        cmp_messages::PatchReading {
            on_object: self.on_object,
            object_coverage: self.object_coverage,
            min_mean_depth_m: self.min_mean_depth_m,
            normal: self.surface.map(|s| s.normal.normal),
            curvatures: self.surface.map(|s| [s.curvatures.k1, s.curvatures.k2]),
        }
    }
}

/// The features extracted at the patch centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceFeatures {
    /// The TLS normal (ALGORITHM.md 2.3).
    pub normal: SurfaceNormal,
    /// The quadric-fit curvatures (ALGORITHM.md 2.4), without noise.
    pub curvatures: PrincipalCurvatures,
    /// `|k1 - k2| >= pc1_is_pc2_threshold`; false when the fit is invalid.
    pub pose_fully_defined: bool,
    /// RGB of the centre pixel, alpha 255.
    pub rgba: [u8; 4],
    /// HSV of the centre pixel (ALGORITHM.md 2.5).
    pub hsv: [f64; 3],
}

impl SurfaceFeatures {
    /// `valid_sn && valid_pc`.
    pub fn valid(&self) -> bool {
        self.normal.valid && self.curvatures.valid
    }

    /// Rows `[n; d1; d2]`; the zero rows of an invalid fit included (ALGORITHM.md 2.4).
    pub fn pose_vectors(&self) -> PoseVectors {
        PoseVectors::new(
            self.normal.normal,
            self.curvatures.dir1,
            self.curvatures.dir2,
        )
    }
}

impl Percept {
    /// Extracts the percept of `image` (ALGORITHM.md 2.2-2.5).
    ///
    /// # Panics
    /// If the image's buffers do not hold `width * height` pixels.
    pub fn extract(image: &CameraImage, config: &SensorModuleConfig) -> Self {
        Self::extract_with(image, config, true)
    }

    /// [`Self::extract`], with the principal-curvature fit (ALGORITHM.md 2.4) only when
    /// `fit_curvatures`; otherwise the curvatures are Monty's invalid result (zeros).
    ///
    /// # Panics
    /// If the image's buffers do not hold `width * height` pixels.
    pub fn extract_with(
        image: &CameraImage,
        config: &SensorModuleConfig,
        fit_curvatures: bool,
    ) -> Self {
        let pixels = image.width * image.height;
        assert!(
            pixels > 0 && image.depth_m.len() == pixels && image.rgb.len() == 3 * pixels,
            "sensor '{}': image buffers do not match {}x{} pixels",
            image.sensor_id,
            image.width,
            image.height
        );
        let clip = config.is_surface_sm.then_some(config.clip_value_m);
        let mask = ObjectMask::new(image, clip);
        let cloud = PatchCloud::new(image, &mask);
        let object_coverage = mask.object_coverage();
        let on_object = cloud.centre_on_mask();
        let extract = on_object || (config.is_surface_sm && object_coverage > 0.0);
        let mut work = ExtractionWork {
            pixels,
            width: image.width,
            cloud_points: cloud.points().len(),
            ..ExtractionWork::default()
        };
        let surface = extract.then(|| {
            let width = image.width as f64;
            // ALGORITHM.md 2.3 step 5: z_C, the camera's backward axis, in B.
            let camera_backward = image.body_from_camera.rotation * Vec3::z();
            let (normal, summed, decomposed) = surface_normal_counted(
                &cloud,
                width / config.normal_neighbor_patch_frac,
                &camera_backward,
            );
            work.normal_points = summed;
            work.normal_decomposed = decomposed;
            let curvatures = if fit_curvatures {
                let (curvatures, fit) = principal_curvatures_counted(
                    &cloud,
                    &normal.normal,
                    width / config.curvature_neighbor_patch_frac,
                );
                work.fit = fit;
                curvatures
            } else {
                crate::curvature::PrincipalCurvatures::invalid()
            };
            let [r, g, b] = image.rgb_at(image.height / 2, image.width / 2);
            SurfaceFeatures {
                normal,
                curvatures,
                // ALGORITHM.md 2.4: computed also for an invalid fit (zeros: false).
                pose_fully_defined: (curvatures.k1 - curvatures.k2).abs()
                    >= config.pc1_is_pc2_threshold,
                rgba: [r, g, b, 255],
                hsv: rgb_to_hsv([r, g, b]),
            }
        });
        Self {
            location: cloud.centre_in_body(),
            on_object,
            object_coverage,
            min_mean_depth_m: mask.min_mean_depth_m(),
            surface,
            work,
        }
    }

    /// The noise-free State of this percept (ALGORITHM.md 2.5), delivered
    /// (`pass_message`) and processed iff on the object with both fits valid. Any
    /// non-finite value drops the features and makes the State location-only.
    pub fn to_state(&self, sensor_id: &str, config: &SensorModuleConfig) -> State {
        let mut state = State {
            location: Some(self.location),
            morphological_features: MorphologicalFeatures {
                pose_vectors: None,
                pose_fully_defined: None,
                on_object: if self.on_object { 1.0 } else { 0.0 },
            },
            non_morphological_features: Features {
                object_coverage: config
                    .has(FeatureName::ObjectCoverage)
                    .then_some(self.object_coverage),
                ..Features::default()
            },
            confidence: 1.0,
            pass_message: true,
            process_features_in_lm: false,
            sender_id: sensor_id.to_owned(),
            sender_type: SenderType::SensorModule,
            displacement: None,
        };
        if let Some(surface) = &self.surface {
            state.morphological_features.pose_vectors = Some(surface.pose_vectors());
            state.morphological_features.pose_fully_defined = Some(surface.pose_fully_defined);
            state.non_morphological_features = self.features(surface, config);
            // ALGORITHM.md 2.5: process_features_in_lm = on_object && valid_sn && valid_pc.
            state.process_features_in_lm = self.on_object && surface.valid();
        }
        if !state_is_finite(&state) {
            // ALGORITHM.md 2.5 "NaN": never put a non-finite value into a State.
            state.morphological_features.pose_vectors = None;
            state.morphological_features.pose_fully_defined = None;
            state.non_morphological_features = Features::default();
            state.process_features_in_lm = false;
            if !self.location.iter().all(|x| x.is_finite()) {
                state.location = None;
            }
        }
        state
    }

    /// The configured non-morphological features of an extracted percept (ALGORITHM.md
    /// 2.4, 2.5).
    fn features(&self, surface: &SurfaceFeatures, config: &SensorModuleConfig) -> Features {
        let want = |feature| config.has(feature);
        let curvatures = &surface.curvatures;
        let (k1, k2) = (curvatures.k1, curvatures.k2);
        // ALGORITHM.md 2.4: the raw curvature features are sent only if both fits are valid.
        let valid = surface.valid();
        let curvature = |feature| valid && want(feature);
        let gaussian = k1 * k2;
        let mean = 0.5 * (k1 + k2);
        Features {
            hsv: want(FeatureName::Hsv).then_some(surface.hsv),
            principal_curvatures_log: want(FeatureName::PrincipalCurvaturesLog)
                .then(|| [log_sign(k1), log_sign(k2)]),
            principal_curvatures: curvature(FeatureName::PrincipalCurvatures).then_some([k1, k2]),
            object_coverage: want(FeatureName::ObjectCoverage).then_some(self.object_coverage),
            min_depth: self
                .min_mean_depth_m
                .filter(|_| want(FeatureName::MinDepth))
                .map(|(min, _)| min),
            mean_depth: self
                .min_mean_depth_m
                .filter(|_| want(FeatureName::MeanDepth))
                .map(|(_, mean)| mean),
            rgba: want(FeatureName::Rgba).then_some(surface.rgba),
            gaussian_curvature: curvature(FeatureName::GaussianCurvature).then_some(gaussian),
            mean_curvature: curvature(FeatureName::MeanCurvature).then_some(mean),
            gaussian_curvature_sc: curvature(FeatureName::GaussianCurvatureSc)
                .then(|| scale_clip(gaussian, GAUSSIAN_CURVATURE_CLIP)),
            mean_curvature_sc: curvature(FeatureName::MeanCurvatureSc)
                .then(|| scale_clip(mean, MEAN_CURVATURE_CLIP)),
            object_id: None,
        }
    }
}

/// Clip of `gaussian_curvature_sc` ([sp] `scale_clip`, ALGORITHM.md 2.4).
const GAUSSIAN_CURVATURE_CLIP: f64 = 4096.0;
/// Clip of `mean_curvature_sc`.
const MEAN_CURVATURE_CLIP: f64 = 256.0;

/// `sign(k) ln(1 + |k|)` ([sp] `log_sign`, ALGORITHM.md 2.4): natural log, no clipping.
pub fn log_sign(k: f64) -> f64 {
    k.signum() * k.abs().ln_1p()
}

/// `sign(x) sqrt(|clamp(x, -clip, clip)|)` ([sp] `scale_clip`).
fn scale_clip(x: f64, clip: f64) -> f64 {
    x.signum() * x.abs().min(clip).sqrt()
}

/// True when every number the State carries is finite.
fn state_is_finite(state: &State) -> bool {
    let m = &state.morphological_features;
    let f = &state.non_morphological_features;
    let location_ok = state
        .location
        .is_none_or(|l| l.iter().all(|x| x.is_finite()));
    let pose_ok = m.pose_vectors.is_none_or(|p| p.is_finite());
    let scalars = [
        f.object_coverage,
        f.min_depth,
        f.mean_depth,
        f.gaussian_curvature,
        f.mean_curvature,
        f.gaussian_curvature_sc,
        f.mean_curvature_sc,
    ];
    let vectors = f
        .hsv
        .iter()
        .flatten()
        .chain(f.principal_curvatures_log.iter().flatten());
    let vectors = vectors.chain(f.principal_curvatures.iter().flatten());
    location_ok
        && pose_ok
        && m.on_object.is_finite()
        && scalars.iter().flatten().all(|x| x.is_finite())
        && vectors.into_iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_sign_matches_the_spec_examples() {
        assert_eq!(log_sign(0.0), 0.0);
        assert!((log_sign(10.0) - 2.398).abs() < 1e-3);
        assert!((log_sign(-100.0) + 4.615).abs() < 1e-3);
    }

    #[test]
    fn scale_clip_clips_then_takes_the_signed_root() {
        assert_eq!(scale_clip(16.0, 4096.0), 4.0);
        assert_eq!(scale_clip(-10_000.0, 4096.0), -64.0);
        assert_eq!(scale_clip(300.0, 256.0), 16.0);
    }
}
