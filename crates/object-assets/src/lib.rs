//! Object assets for the environment: the YCB importer and a built-in procedural object
//! set, both producing normalised meshes (y up, bounding box centred at the origin, the
//! body frame of ALGORITHM.md, "How to read it", item 4) as OBJ files, with PNG textures,
//! in a cache directory.
//!
//! Invariant: object-assets never talks to a renderer; it produces normalised OBJ/PNG files
//! in a cache. It knows nothing of MuJoCo or MJCF (`env-mujoco` composes those from an
//! [`ObjectAsset`]), and it never writes outside the cache directory it is given.
//!
//! Cache layout: `<cache_dir>/ycb/<name>/{model.obj, texture.png, manifest.json}` (the
//! manifest records each source's path relative to the YCB folder and its content, and a
//! cached import is used only when the sources under the folder given now match) and
//! `<cache_dir>/builtin/<name>/{model.obj, manifest.json}`. Every file is written
//! atomically, and the manifest last, so a killed run or two concurrent imports of one
//! object never leave a half-written file that a later run would trust.

mod builtin;
mod cache;
mod error;
mod import;
pub mod mesh;
mod mtl;
mod obj;
#[cfg(test)]
mod parser_properties;
mod source;
mod ycb;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

pub use builtin::{builtin_mesh, builtin_object, builtin_object_names, builtin_objects};
pub use error::AssetError;
pub use import::import_ycb;
pub use source::ObjectSource;
pub use ycb::{monty_name, resolve_ycb_name, ycb_object_names, YcbEntry};

/// One object ready for a renderer: a normalised mesh in the model frame (metres, y up,
/// bounding box centred at the origin) and its appearance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectAsset {
    /// Monty name, e.g. `"mug"`, `"a_cups"`, `"c_lego_duplo"`.
    pub name: String,
    /// Absolute path of the normalised OBJ in the cache: one shape, triangles only.
    pub mesh_obj: PathBuf,
    /// Absolute path of the PNG texture (RGB, square), if the object is textured.
    pub texture_png: Option<PathBuf>,
    /// Flat colour, RGBA in 0..1: the object's colour when `texture_png` is `None`,
    /// `[1, 1, 1, 1]` when textured.
    pub rgba: [f32; 4],
    /// Half extents of the normalised mesh's bounding box, metres, in the model frame.
    pub bbox_half_extents_m: [f64; 3],
    /// What the object was made from, 32 hex digits: for a YCB object a digest of its
    /// source files' contents (OBJ, MTL, texture), the importer's format version and
    /// options; for a built-in one, of its generated mesh and colour. Equal digests mean
    /// equal assets, so a model trained on one is valid for the other.
    pub source_digest: String,
}

/// Options of [`import_ycb`]. Changing them invalidates cached imports.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImportOptions {
    /// Edge length in pixels of the square PNG texture (1..=16384). MuJoCo loads a 1024²
    /// texture in 0.06 s instead of 0.42 s for 4096² (MUJOCO.md section 4).
    pub texture_size: u32,
}

impl Default for ImportOptions {
    fn default() -> Self {
        Self { texture_size: 1024 }
    }
}
