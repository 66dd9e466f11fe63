//! The sensor module (ALGORITHM.md section 2): turns one RGB-D camera patch into a CMP
//! [`State`]. Each step builds the on-object mask, back-projects the patch, fits the
//! surface normal and the principal curvatures, reads the centre colour, then applies the
//! noise model, the motor-only flag, the feature-change filter and the "new colour"
//! override, in Monty's order (`CameraSM.step`).
//!
//! Invariant: sensor-module is pure computation: it never touches a renderer, file or
//! clock. It reads [`CameraImage`]s and emits [`State`]s; all randomness comes from a
//! generator seeded by the caller, so a run replays exactly from its seeds and images.

pub mod cloud;
pub mod colour;
pub mod config;
pub mod curvature;
pub mod filter;
pub mod flops;
/// The on-object mask (ALGORITHM.md 2.2), which the motor policies read too: it lives in
/// `environment` beside the image it is computed from.
pub use environment::mask;
pub mod noise;
pub mod normal;
pub mod percept;

use cmp_messages::State;
use environment::CameraImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use config::{ConfigError, DeltaThreshold, FeatureName, NoiseParams, SensorModuleConfig};
pub use curvature::PrincipalCurvatures;
pub use filter::FeatureChangeFilter;
pub use normal::SurfaceNormal;
pub use percept::{ExtractionWork, Percept, SurfaceFeatures};

/// One sensor module: a patch sensor's feature extraction plus its per-episode state (the
/// filter's reference percept and the noise generator).
#[derive(Debug, Clone)]
pub struct SensorModule {
    sensor_id: String,
    config: SensorModuleConfig,
    filter: Option<FeatureChangeFilter>,
    rng: ChaCha8Rng,
    /// The operations counted since the last [`Self::take_flops`], when counting.
    flops: Option<u64>,
}

impl SensorModule {
    /// A sensor module named `sensor_id` (the States' `sender_id`), its noise generator
    /// seeded with `seed`. Fails if `config` does not validate.
    pub fn new(
        sensor_id: impl Into<String>,
        config: SensorModuleConfig,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            sensor_id: sensor_id.into(),
            filter: config
                .delta_thresholds
                .clone()
                .map(FeatureChangeFilter::new),
            config,
            rng: ChaCha8Rng::seed_from_u64(seed),
            flops: None,
        })
    }

    /// The module's sensor id.
    pub fn sensor_id(&self) -> &str {
        &self.sensor_id
    }

    /// The module's configuration.
    pub fn config(&self) -> &SensorModuleConfig {
        &self.config
    }

    /// The feature-change filter, when configured.
    pub fn filter(&self) -> Option<&FeatureChangeFilter> {
        self.filter.as_ref()
    }

    /// Counts the operations of every step from now on (ALGORITHM.md 8.10; [`flops`]).
    pub fn count_flops(&mut self) {
        self.flops.get_or_insert(0);
    }

    /// The operations counted since counting began or the last call, when counting.
    pub fn take_flops(&mut self) -> Option<u64> {
        self.flops.as_mut().map(std::mem::take)
    }

    /// Start of an episode: the filter forgets its reference (ALGORITHM.md 2.6) and the
    /// noise generator is reseeded with `episode_seed`. Not to be called on jumps.
    pub fn reset(&mut self, episode_seed: u64) {
        if let Some(filter) = &mut self.filter {
            filter.reset();
        }
        self.rng = ChaCha8Rng::seed_from_u64(episode_seed);
    }

    /// One step: the State for `image`. `motor_only` marks a step whose message is not
    /// delivered (`pass_message = false`; ALGORITHM.md 2.5).
    pub fn step(&mut self, image: &CameraImage, motor_only: bool) -> State {
        self.step_with_percept(image, motor_only).0
    }

    /// One step, also returning the raw, noise-free percept (the surface policy's input).
    ///
    /// # Panics
    /// If the image's buffers do not hold `width * height` pixels.
    pub fn step_with_percept(&mut self, image: &CameraImage, motor_only: bool) -> (State, Percept) {
        self.step_with_percept_reading(image, motor_only, true)
    }

    /// [`Self::step_with_percept`] for a motor-only step whose caller does not read the
    /// principal curvatures (`reads_curvatures = false`). Then, when nothing else can see
    /// them either, that is without noise (which draws random numbers for the curvature
    /// features) and without the feature-change filter (which compares them), the
    /// quadric fit is skipped: the percept's curvatures are Monty's invalid result, and
    /// the undelivered State's curvature features, curvature directions and
    /// `pose_fully_defined` are those of that result. The location, normal, depths and
    /// coverage are exactly those of a full step.
    ///
    /// # Panics
    /// If the image's buffers do not hold `width * height` pixels.
    pub fn step_with_percept_reading(
        &mut self,
        image: &CameraImage,
        motor_only: bool,
        reads_curvatures: bool,
    ) -> (State, Percept) {
        let skip = motor_only
            && !reads_curvatures
            && self.filter.is_none()
            && self.config.noise_params.is_none();
        // ALGORITHM.md 2 (`CameraSM.step`): process, noise, motor-only flag, filter; then
        // the paper's new-colour override (2.7).
        let percept = Percept::extract_with(image, &self.config, !skip);
        let mut state = percept.to_state(&self.sensor_id, &self.config);
        noise::add_noise(&mut state, &self.config.noise_params, &mut self.rng);
        if motor_only {
            state.pass_message = false;
        }
        if let Some(filter) = &mut self.filter {
            filter.apply(&mut state);
        }
        if self.config.new_colour {
            noise::apply_new_colour(&mut state);
        }
        if let Some(count) = &mut self.flops {
            let surface = percept.surface.is_some();
            *count += flops::step(
                &percept.work,
                &self.config,
                surface,
                state.process_features_in_lm,
            );
        }
        (state, percept)
    }
}
