//! The one error type of the crate. Every variant names the file (and line) or the object
//! id a user can fix, and what was expected there.

use std::path::PathBuf;

use thiserror::Error;

/// Everything that can go wrong while importing or generating an object asset.
#[derive(Debug, Error)]
pub enum AssetError {
    /// The object's mesh file does not exist.
    #[error("missing mesh: expected an OBJ file at {path}")]
    MeshNotFound {
        /// Where the mesh was expected.
        path: PathBuf,
    },

    /// A line of an OBJ file could not be understood.
    #[error("{path} line {line}: {message}")]
    ObjParse {
        /// The OBJ file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong and what was expected.
        message: String,
    },

    /// An OBJ file parsed but holds no faces.
    #[error("{path}: the OBJ file has no faces (expected at least one `f` line)")]
    EmptyMesh {
        /// The OBJ file.
        path: PathBuf,
    },

    /// An OBJ file's `mtllib` names a material library that does not exist.
    #[error("missing material library '{name}' named by {obj} line {line} (looked for {path})")]
    MtlNotFound {
        /// The name as written after `mtllib`.
        name: String,
        /// Where it was looked for.
        path: PathBuf,
        /// The OBJ file naming it.
        obj: PathBuf,
        /// 1-based line number in the OBJ file.
        line: usize,
    },

    /// A line of an MTL file could not be understood.
    #[error("{path} line {line}: {message}")]
    MtlParse {
        /// The MTL file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was wrong and what was expected.
        message: String,
    },

    /// A material's `map_Kd` names a texture file that does not exist.
    #[error("missing texture '{name}' named by {mtl} line {line} (looked for {path})")]
    TextureNotFound {
        /// The file name as written in the MTL file.
        name: String,
        /// Where it was looked for (relative names resolve against the MTL's folder).
        path: PathBuf,
        /// The MTL file naming it.
        mtl: PathBuf,
        /// 1-based line number in the MTL file.
        line: usize,
    },

    /// A texture exists but could not be read or decoded as an image.
    #[error("unreadable texture {path} named by {mtl} line {line}: {source} (expected a PNG or JPEG image)")]
    TextureDecode {
        /// The texture file.
        path: PathBuf,
        /// The MTL file naming it.
        mtl: PathBuf,
        /// 1-based line number in the MTL file.
        line: usize,
        /// The decoder's complaint.
        source: image::ImageError,
    },

    /// A texture could not be encoded as PNG.
    #[error("could not encode texture {path} as PNG: {source}")]
    TextureEncode {
        /// The PNG that was being written.
        path: PathBuf,
        /// The encoder's complaint.
        source: image::ImageError,
    },

    /// The requested YCB object is not in the YCB directory.
    #[error("unknown object '{id}' in {ycb_dir}: expected a Monty name (\"mug\", \"a_cups\") or a directory name (\"025_mug\"); {hint}")]
    UnknownObject {
        /// The id as given.
        id: String,
        /// The YCB directory searched.
        ycb_dir: PathBuf,
        /// A few known names, closest first.
        hint: String,
    },

    /// The requested built-in object does not exist.
    #[error("unknown built-in object '{name}': expected one of {known}")]
    UnknownBuiltin {
        /// The name as given.
        name: String,
        /// All built-in names, comma separated.
        known: String,
    },

    /// The YCB directory holds no `<id>/google_16k/textured.obj` at all.
    #[error("no YCB meshes in {ycb_dir}: expected sub-directories <id>_<name>/google_16k/textured.obj (e.g. 025_mug/google_16k/textured.obj)")]
    NoYcbMeshes {
        /// The YCB directory searched.
        ycb_dir: PathBuf,
    },

    /// An [`ImportOptions`](crate::ImportOptions) value is out of range.
    #[error("invalid import option {key} = {value}: expected {expected}")]
    InvalidOption {
        /// The option's name.
        key: &'static str,
        /// The value given.
        value: String,
        /// The accepted range.
        expected: &'static str,
    },

    /// A mesh to be written is inconsistent (an index out of range, a non-finite coordinate).
    #[error("invalid mesh for {path}: {message}")]
    InvalidMesh {
        /// The file that was to be written.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },

    /// A file-system operation failed.
    #[error("could not {action} {path}: {source}")]
    Io {
        /// What was being done ("read", "create directory", ...).
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The operating system's complaint.
        source: std::io::Error,
    },

    /// A cache manifest could not be encoded.
    #[error("could not encode manifest {path}: {source}")]
    ManifestEncode {
        /// The manifest file.
        path: PathBuf,
        /// The encoder's complaint.
        source: serde_json::Error,
    },
}

impl AssetError {
    /// Shorthand for [`AssetError::Io`].
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> Self {
        Self::Io {
            action,
            path: path.into(),
            source,
        }
    }
}
