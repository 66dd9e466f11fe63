//! The agent's sensors: the patch and view-finder ids, and the multi-patch layout
//! (ALGORITHM.md 7.1).

use serde::{Deserialize, Serialize};

/// The patch sensor's id (one patch).
pub const PATCH: &str = "patch";
/// The view finder's id.
pub const VIEW_FINDER: &str = "view_finder";

/// Where the patches sit on the mount (ALGORITHM.md 7.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatchLayout {
    /// The paper's square grid ordered by distance from the centre, 1 cm apart.
    PaperGrid,
    /// Monty HEAD's 5-patch cross (centre, up, down, right, left; 1 cm).
    MontyCross,
}

/// The multi-patch agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PatchesConfig {
    /// Number of patches (= learning modules); 1 is the single-LM system.
    pub count: usize,
    /// Their layout.
    pub layout: PatchLayout,
    /// Train one model set per LM, each from its own patch (ALGORITHM.md 3.2; the
    /// default); `false` gives every LM the central patch's single-LM models (quicker
    /// to train, the same frame).
    pub per_lm_models: bool,
}

impl Default for PatchesConfig {
    fn default() -> Self {
        Self {
            count: 1,
            layout: PatchLayout::PaperGrid,
            per_lm_models: true,
        }
    }
}

/// Paper grid offsets in cm, in order (ALGORITHM.md 7.1).
const PAPER_GRID_CM: [[f64; 2]; 16] = [
    [0.0, 0.0],
    [1.0, 0.0],
    [0.0, -1.0],
    [-1.0, 0.0],
    [0.0, 1.0],
    [1.0, 1.0],
    [1.0, -1.0],
    [-1.0, -1.0],
    [-1.0, 1.0],
    [2.0, 0.0],
    [0.0, -2.0],
    [-2.0, 0.0],
    [0.0, 2.0],
    [1.0, 2.0],
    [2.0, 1.0],
    [2.0, -1.0],
];
/// HEAD's 5-patch cross in cm: (0,0), (0,1), (0,-1), (1,0), (-1,0).
const MONTY_CROSS_CM: [[f64; 2]; 5] =
    [[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 0.0], [-1.0, 0.0]];

impl PatchesConfig {
    /// The patches' mount offsets in metres, or an error naming the limit.
    pub fn offsets_m(&self) -> Result<Vec<[f64; 3]>, String> {
        let table: &[[f64; 2]] = match self.layout {
            PatchLayout::PaperGrid => &PAPER_GRID_CM,
            PatchLayout::MontyCross => &MONTY_CROSS_CM,
        };
        if self.count == 0 || self.count > table.len() {
            return Err(format!(
                "{:?} has 1 to {} patches, not {}",
                self.layout,
                table.len(),
                self.count
            ));
        }
        Ok(table[..self.count]
            .iter()
            .map(|[x, y]| [x / 100.0, y / 100.0, 0.0])
            .collect())
    }

    /// The patch sensor ids: `patch` for one patch, else `patch_0` ...
    pub fn ids(&self) -> Vec<String> {
        if self.count == 1 {
            vec![PATCH.to_owned()]
        } else {
            (0..self.count).map(|i| format!("patch_{i}")).collect()
        }
    }
}
