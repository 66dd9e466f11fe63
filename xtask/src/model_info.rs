//! `cargo xtask model-info MODEL...`: what model files hold: objects, points per object,
//! values per point, file size, and the parameter count as the paper counts it
//! (ALGORITHM.md 8.10, `scripts/count_monty_params.py`: per object 28 feature values
//! and 3 location values per node, plus 2 per feature-mapping key, 13 keys; edges and
//! norms excluded), beside the values our files store.

use std::path::PathBuf;

use anyhow::{Context, Result};
use learning_module::{ModelStore, ObjectModel};

/// Monty's stored feature values per node (8.10).
pub const PAPER_FEATURES_PER_NODE: usize = 28;
/// Location values per node.
pub const PAPER_LOCATION_PER_NODE: usize = 3;
/// Monty's feature-mapping keys per object, 2 values each (8.10).
pub const PAPER_MAPPING_KEYS: usize = 13;
/// The paper's count for its 77-object distant-agent model (Fig. 8 text).
pub const PAPER_PARAMETERS: f64 = 4.0e6;

/// `cargo xtask model-info` options.
#[derive(Debug, clap::Args)]
pub struct Options {
    /// Model files (`models/*.tbsm`); several (e.g. one per LM) are totalled too.
    #[arg(required = true, value_name = "MODEL")]
    pub models: Vec<PathBuf>,
    /// Also one line per object.
    #[arg(long)]
    pub objects: bool,
}

/// The counts of one model file (or of several, summed).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    /// Object models.
    pub objects: usize,
    /// Points (Monty's graph nodes), over all objects.
    pub points: usize,
    /// The values the file stores: per point location (3), pose vectors (9), the flag
    /// (1), hsv (3) and log curvatures (2) where present; per object `p_first` (3).
    pub stored_values: usize,
    /// Parameters by the paper's definition.
    pub paper_parameters: usize,
    /// Bytes on disk.
    pub file_bytes: u64,
}

impl Counts {
    /// The counts of `models` (file size not included).
    pub fn of(models: &[ObjectModel]) -> Self {
        let mut counts = Self::default();
        for model in models {
            let n = model.len();
            counts.objects += 1;
            counts.points += n;
            let hsv = model.hsv().iter().filter(|h| h.is_some()).count();
            let curvatures = (model.principal_curvatures_log().iter())
                .filter(|c| c.is_some())
                .count();
            counts.stored_values += 3 + 13 * n + 3 * hsv + 2 * curvatures;
            counts.paper_parameters +=
                (PAPER_FEATURES_PER_NODE + PAPER_LOCATION_PER_NODE) * n + 2 * PAPER_MAPPING_KEYS;
        }
        counts
    }

    fn add(&mut self, other: &Counts) {
        self.objects += other.objects;
        self.points += other.points;
        self.stored_values += other.stored_values;
        self.paper_parameters += other.paper_parameters;
        self.file_bytes += other.file_bytes;
    }
}

pub fn run(options: Options) -> Result<()> {
    let mut total = Counts::default();
    for path in &options.models {
        let store = ModelStore::load(path)?;
        let mut counts = Counts::of(store.models());
        counts.file_bytes = std::fs::metadata(path)
            .with_context(|| format!("reading {}", path.display()))?
            .len();
        println!("{}", path.display());
        print_counts(&counts, store.models());
        if options.objects {
            println!("  object: points, stored values, paper parameters");
            for model in store.models() {
                let c = Counts::of(std::slice::from_ref(model));
                println!(
                    "    {}: {}, {}, {}",
                    model.id(),
                    c.points,
                    c.stored_values,
                    c.paper_parameters
                );
            }
        }
        total.add(&counts);
    }
    if options.models.len() > 1 {
        println!("all {} files", options.models.len());
        println!(
            "  objects {}, points {}, stored values {}, parameters (paper's count) {} ({:.2} M), \
             {:.1} MiB",
            total.objects,
            total.points,
            total.stored_values,
            total.paper_parameters,
            total.paper_parameters as f64 / 1e6,
            total.file_bytes as f64 / (1024.0 * 1024.0)
        );
    }
    println!(
        "the paper (Fig. 8): about {:.0} million parameters for its 77-object distant-agent \
         model (about 129,000 nodes)",
        PAPER_PARAMETERS / 1e6
    );
    Ok(())
}

fn print_counts(counts: &Counts, models: &[ObjectModel]) {
    let mut sizes: Vec<usize> = models.iter().map(ObjectModel::len).collect();
    sizes.sort_unstable();
    let median = match sizes.len() {
        0 => 0.0,
        n if n % 2 == 1 => sizes[n / 2] as f64,
        n => 0.5 * (sizes[n / 2 - 1] + sizes[n / 2]) as f64,
    };
    println!(
        "  {} objects; points per object min {}, median {median}, max {}; {} points",
        counts.objects,
        sizes.first().copied().unwrap_or(0),
        sizes.last().copied().unwrap_or(0),
        counts.points
    );
    println!(
        "  values per point: location 3, pose vectors 9, flags 1, hsv 3 and log curvatures 2 \
         where learned: {:.2} on average; {} stored values",
        if counts.points == 0 {
            0.0
        } else {
            (counts.stored_values - 3 * counts.objects) as f64 / counts.points as f64
        },
        counts.stored_values
    );
    println!(
        "  parameters by the paper's count (31 per point + 26 per object): {} ({:.2} M); file \
         {:.1} MiB",
        counts.paper_parameters,
        counts.paper_parameters as f64 / 1e6,
        counts.file_bytes as f64 / (1024.0 * 1024.0)
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use cmp_messages::{PoseVectors, Vec3};
    use learning_module::FeatureObservation;

    /// Two objects of 2 and 3 points: the paper's count is 31 per point plus 26 per
    /// object, and the stored values follow the file format.
    #[test]
    fn counts_follow_the_papers_definition_and_the_file_format() {
        let config = learning_module::LearnerConfig::default();
        let point = |x: f64, hsv: bool| FeatureObservation {
            location: Vec3::new(x, 0.0, 0.0),
            pose_vectors: PoseVectors {
                normal: Vec3::z(),
                dir1: Vec3::x(),
                dir2: Vec3::y(),
            },
            pose_fully_defined: true,
            hsv: hsv.then_some([0.1, 0.5, 0.5]),
            principal_curvatures_log: Some([0.0, 0.0]),
        };
        let mut a = ObjectModel::new("a", Vec3::zeros());
        a.extend(&[point(0.0, true), point(0.1, false)], &config);
        let mut b = ObjectModel::new("b", Vec3::zeros());
        b.extend(
            &[point(0.0, true), point(0.1, true), point(0.2, true)],
            &config,
        );
        let counts = Counts::of(&[a, b]);
        assert_eq!((counts.objects, counts.points), (2, 5));
        assert_eq!(counts.paper_parameters, 31 * 5 + 2 * 26);
        // p_first per object; 13 per point; hsv on 4 points; curvatures on 5.
        assert_eq!(counts.stored_values, 2 * 3 + 13 * 5 + 3 * 4 + 2 * 5);
    }
}
