//! The YCB importer: scan OBJ + MTL + texture in, normalised `model.obj` + `texture.png`
//! + `manifest.json` out, in `<cache_dir>/ycb/<name>/`.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::codecs::png::{CompressionType, FilterType as PngFilter, PngEncoder};
use image::imageops::FilterType;
use image::{ImageEncoder, ImageReader, RgbImage};
use serde::{Deserialize, Serialize};

use crate::cache::{self, OutputFile, SourceFile};
use crate::mesh::Mesh;
use crate::mtl::{self, Material};
use crate::obj::{self, Named, ParsedObj};
use crate::ycb::{resolve_ycb_name, YcbEntry};
use crate::{AssetError, ImportOptions, ObjectAsset};

/// Bump when the importer's output for the same sources changes.
const FORMAT_VERSION: u32 = 2;
const MODEL_FILE: &str = "model.obj";
const TEXTURE_FILE: &str = "texture.png";
const MANIFEST_FILE: &str = "manifest.json";
/// Largest accepted `texture_size`; MuJoCo's own offscreen limit is 16384.
const MAX_TEXTURE_SIZE: u32 = 16384;
/// Flat colour of an untextured scan whose material gives no `Kd`.
const DEFAULT_GREY: [f32; 4] = [0.6, 0.6, 0.6, 1.0];

/// What `manifest.json` records: enough to decide a cache hit without reading the mesh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    format_version: u32,
    entry: YcbEntry,
    options: ImportOptions,
    /// The OBJ, the MTL (if any) and the texture (if any), as read, relative to the YCB
    /// folder: a cache hit needs the same contents under the current folder.
    sources: Vec<SourceFile>,
    /// `model.obj` and, if textured, `texture.png`.
    outputs: Vec<OutputFile>,
    rgba: [f32; 4],
    bbox_half_extents_m: [f64; 3],
    vertex_count: usize,
    triangle_count: usize,
}

/// How an object looks, from its MTL file.
struct Appearance {
    /// The MTL file consulted (recorded as a source even when absent).
    mtl: Option<PathBuf>,
    /// The diffuse texture, if the material has one.
    texture: Option<TextureSource>,
    /// The material's flat colour.
    rgba: [f32; 4],
}

/// The diffuse texture chosen for an object: the file and the MTL line naming it.
pub(crate) struct TextureSource {
    pub(crate) path: PathBuf,
    pub(crate) mtl: PathBuf,
    pub(crate) line: usize,
}

/// Imports YCB object `name` (a Monty name such as `"mug"` or a directory name such as
/// `"025_mug"`) from `ycb_dir` into `cache_dir`, or returns the cached import when its
/// manifest still matches the sources and options.
///
/// The mesh is rotated from the scan frame (z up) into the body frame (y up) by −90° about
/// x, `(x, y, z) -> (x, z, −y)`, and centred on its bounding box (ALGORITHM.md, "How to
/// read it", item 4). UVs are kept exactly as given: MuJoCo flips `v` itself.
pub fn import_ycb(
    ycb_dir: &Path,
    name: &str,
    cache_dir: &Path,
    options: &ImportOptions,
) -> Result<ObjectAsset, AssetError> {
    validate(options)?;
    let ycb_dir = cache::absolute(ycb_dir)?;
    let entry = resolve_ycb_name(&ycb_dir, name)?;
    let out_dir = cache::absolute(cache_dir)?.join("ycb").join(&entry.name);
    let manifest_path = out_dir.join(MANIFEST_FILE);

    if let Some(manifest) = cache::read_manifest::<Manifest>(&manifest_path) {
        if is_current(&manifest, &entry, options, &ycb_dir, &out_dir) {
            tracing::debug!("{}: cache hit in {}", entry.name, out_dir.display());
            return Ok(asset_from(&manifest, &out_dir));
        }
    }
    let scan = read_scan(&ycb_dir, &entry, &out_dir, options)?;
    let mut mesh = scan.mesh;
    scan_to_body(&mut mesh);
    let half_extents = mesh.bbox().map(|b| b.half_extents()).unwrap_or_default();
    let outputs = write_outputs(&out_dir, &mesh, scan.texture_png.as_deref())?;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        entry,
        options: options.clone(),
        sources: scan.sources,
        outputs,
        rgba: scan.rgba,
        bbox_half_extents_m: half_extents,
        vertex_count: mesh.positions.len(),
        triangle_count: mesh.triangle_count(),
    };
    // The manifest goes last: its presence certifies the files before it.
    cache::write_manifest(&manifest_path, &manifest)?;
    Ok(asset_from(&manifest, &out_dir))
}

/// What an import reads from the YCB folder.
struct Scan {
    /// The mesh as read, in the scan frame.
    mesh: Mesh,
    /// The files read: the OBJ, the MTL consulted (if any) and the texture (if any).
    sources: Vec<SourceFile>,
    /// The texture converted to PNG, if the material has one.
    texture_png: Option<Vec<u8>>,
    /// The flat colour to render with: white under a texture, else the material's.
    rgba: [f32; 4],
}

/// Reads the scan of `entry` from `ycb_dir`: its OBJ, MTL and texture, the texture
/// converted to a PNG of `options.texture_size`² (to be written into `out_dir`).
fn read_scan(
    ycb_dir: &Path,
    entry: &YcbEntry,
    out_dir: &Path,
    options: &ImportOptions,
) -> Result<Scan, AssetError> {
    let obj_path = entry.mesh_path(ycb_dir);
    tracing::debug!("{}: importing {}", entry.name, obj_path.display());
    if !obj_path.is_file() {
        return Err(AssetError::MeshNotFound { path: obj_path });
    }
    let obj_source = SourceFile::now(ycb_dir, &obj_path);
    let parsed = obj::read(&obj_path)?;
    let appearance = appearance_of(&obj_path, &parsed)?;
    let mut sources = vec![obj_source];
    sources.extend(
        appearance
            .mtl
            .as_deref()
            .map(|mtl| SourceFile::now(ycb_dir, mtl)),
    );
    let texture_png = appearance
        .texture
        .as_ref()
        .map(|t| {
            sources.push(SourceFile::now(ycb_dir, &t.path));
            convert_texture(t, options.texture_size, &out_dir.join(TEXTURE_FILE))
        })
        .transpose()?;
    let rgba = if texture_png.is_some() {
        [1.0; 4]
    } else {
        appearance.rgba
    };
    Ok(Scan {
        mesh: parsed.mesh,
        sources,
        texture_png,
        rgba,
    })
}

/// Validates `mesh` and writes it as `model.obj` into `out_dir` (created if needed),
/// then `texture.png` if there is one; returns what the manifest records of them.
fn write_outputs(
    out_dir: &Path,
    mesh: &Mesh,
    texture_png: Option<&[u8]>,
) -> Result<Vec<OutputFile>, AssetError> {
    cache::create_dir(out_dir)?;
    let mut outputs = Vec::new();
    let model_path = out_dir.join(MODEL_FILE);
    mesh.validate().map_err(|message| AssetError::InvalidMesh {
        path: model_path.clone(),
        message,
    })?;
    let obj_text = mesh.to_obj_string();
    cache::write_atomic(&model_path, obj_text.as_bytes())?;
    outputs.push(OutputFile {
        file: MODEL_FILE.to_string(),
        size: obj_text.len() as u64,
    });
    if let Some(png) = texture_png {
        cache::write_atomic(&out_dir.join(TEXTURE_FILE), png)?;
        outputs.push(OutputFile {
            file: TEXTURE_FILE.to_string(),
            size: png.len() as u64,
        });
    }
    Ok(outputs)
}

/// Scan frame (z up) to body frame (y up): −90° about x, `(x, y, z) -> (x, z, −y)`, so
/// scan +z becomes body +y and scan +y becomes body −z; then centre on the bounding box.
/// A rotation keeps the triangles' winding outward.
fn scan_to_body(mesh: &mut Mesh) {
    mesh.map_positions(|[x, y, z]| [x, z, -y]);
    mesh.centre_on_bbox();
}

fn validate(options: &ImportOptions) -> Result<(), AssetError> {
    if !(1..=MAX_TEXTURE_SIZE).contains(&options.texture_size) {
        return Err(AssetError::InvalidOption {
            key: "texture_size",
            value: options.texture_size.to_string(),
            expected: "a texture edge length in pixels, 1..=16384",
        });
    }
    Ok(())
}

fn is_current(
    manifest: &Manifest,
    entry: &YcbEntry,
    options: &ImportOptions,
    ycb_dir: &Path,
    out_dir: &Path,
) -> bool {
    manifest.format_version == FORMAT_VERSION
        && manifest.entry == *entry
        && manifest.options == *options
        && manifest.sources.iter().all(|s| s.unchanged(ycb_dir))
        && manifest.outputs.iter().all(|o| o.present_in(out_dir))
}

fn asset_from(manifest: &Manifest, out_dir: &Path) -> ObjectAsset {
    let textured = manifest.outputs.iter().any(|o| o.file == TEXTURE_FILE);
    ObjectAsset {
        name: manifest.entry.name.clone(),
        mesh_obj: out_dir.join(MODEL_FILE),
        texture_png: textured.then(|| out_dir.join(TEXTURE_FILE)),
        rgba: manifest.rgba,
        bbox_half_extents_m: manifest.bbox_half_extents_m,
        source_digest: source_digest(manifest),
    }
}

/// The digest of what an import was made from: the importer's format version, its
/// options and each source's relative path and content (see [`ObjectAsset::source_digest`]).
fn source_digest(manifest: &Manifest) -> String {
    let head = serde_json::to_vec(&(
        manifest.format_version,
        &manifest.options,
        &manifest.entry,
        &manifest.sources,
    ))
    .expect("a manifest serialises");
    cache::digest([head.as_slice()])
}

/// The object's appearance. The MTL is the OBJ's first `mtllib`, or `textured.mtl` beside it when it names none.
/// The material is the first `usemtl` one with a texture, else the first with a texture.
fn appearance_of(obj_path: &Path, parsed: &ParsedObj) -> Result<Appearance, AssetError> {
    let (mtl_path, materials) = match materials_of(obj_path, parsed)? {
        (path, Some(materials)) => (path, materials),
        (path, None) => {
            return Ok(Appearance {
                mtl: Some(path),
                texture: None,
                rgba: DEFAULT_GREY,
            })
        }
    };
    let used: Vec<&Material> = parsed
        .materials
        .iter()
        .filter_map(|u| materials.iter().find(|m| m.name == u.name))
        .collect();
    if used.iter().filter(|m| m.diffuse_map.is_some()).count() > 1 {
        tracing::warn!(
            "{}: several textured materials; only the first one's texture is used",
            obj_path.display()
        );
    }
    let kd = used
        .first()
        .copied()
        .or(materials.first())
        .and_then(|m| m.diffuse)
        .map_or(DEFAULT_GREY, |[r, g, b]| [r, g, b, 1.0]);
    let texture = first_texture(&mtl_path, used.iter().copied().chain(materials.iter()))?;
    Ok(Appearance {
        mtl: Some(mtl_path),
        texture,
        rgba: kd,
    })
}

/// The MTL file consulted for the object and its materials: the OBJ's first `mtllib`
/// (an error naming the OBJ line when that file is missing), or else `textured.mtl`
/// beside the OBJ (no materials when that is missing too).
fn materials_of(
    obj_path: &Path,
    parsed: &ParsedObj,
) -> Result<(PathBuf, Option<Vec<Material>>), AssetError> {
    if parsed.mtllibs.len() > 1 {
        tracing::warn!("{}: only the first mtllib is used", obj_path.display());
    }
    match parsed.mtllibs.first() {
        Some(Named { name, line }) => {
            let path = obj::resolve_beside(obj_path, name);
            match mtl::read(&path)? {
                Some(materials) => Ok((path, Some(materials))),
                None => Err(AssetError::MtlNotFound {
                    name: name.clone(),
                    path,
                    obj: obj_path.to_path_buf(),
                    line: *line,
                }),
            }
        }
        None => {
            let path = obj::resolve_beside(obj_path, "textured.mtl");
            let materials = mtl::read(&path)?;
            Ok((path, materials))
        }
    }
}

/// The diffuse texture of the first of `candidates` that has one, resolved beside the
/// MTL at `mtl_path`; an error naming the MTL line when that file is missing.
fn first_texture<'a>(
    mtl_path: &Path,
    mut candidates: impl Iterator<Item = &'a Material>,
) -> Result<Option<TextureSource>, AssetError> {
    let Some(Named { name, line }) = candidates.find_map(|m| m.diffuse_map.as_ref()) else {
        return Ok(None);
    };
    let path = obj::resolve_beside(mtl_path, name);
    if !path.is_file() {
        return Err(AssetError::TextureNotFound {
            name: name.clone(),
            path,
            mtl: mtl_path.to_path_buf(),
            line: *line,
        });
    }
    Ok(Some(TextureSource {
        path,
        mtl: mtl_path.to_path_buf(),
        line: *line,
    }))
}

/// True when a JPEG's last scan (after its last start-of-scan marker, FF DA) is
/// followed by the end-of-image marker FF D9. Inside entropy-coded data every FF byte is
/// stuffed (FF 00) or a restart marker (FF D0-D7), so FF D9 there is the real end.
fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let last_scan = bytes
        .windows(2)
        .rposition(|w| w == [0xFF, 0xDA])
        .unwrap_or(0);
    bytes[last_scan..].windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Decodes the texture (format guessed from its content), resizes it to `size`² with a
/// triangle filter, and encodes it as an RGB PNG (MuJoCo 2.2 reads only PNG).
fn convert_texture(
    texture: &TextureSource,
    size: u32,
    png_path: &Path,
) -> Result<Vec<u8>, AssetError> {
    let bytes = std::fs::read(&texture.path)
        .map_err(|e| texture.decode_error(image::ImageError::IoError(e)))?;
    texture_png(&bytes, texture, size, png_path)
}

impl TextureSource {
    /// A decoding error naming the texture and the MTL line that chose it.
    fn decode_error(&self, source: image::ImageError) -> AssetError {
        AssetError::TextureDecode {
            path: self.path.clone(),
            mtl: self.mtl.clone(),
            line: self.line,
            source,
        }
    }
}

/// [`convert_texture`] on the texture file's bytes.
pub(crate) fn texture_png(
    bytes: &[u8],
    texture: &TextureSource,
    size: u32,
    png_path: &Path,
) -> Result<Vec<u8>, AssetError> {
    let decode_error = |source| texture.decode_error(source);
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| decode_error(image::ImageError::IoError(e)))?;
    // The JPEG decoder fills a truncated scan with grey and reports no error; a whole
    // file ends its last scan with the end-of-image marker.
    if reader.format() == Some(image::ImageFormat::Jpeg) && !jpeg_is_complete(bytes) {
        return Err(decode_error(image::ImageError::Decoding(
            image::error::DecodingError::new(
                image::error::ImageFormatHint::Exact(image::ImageFormat::Jpeg),
                "truncated JPEG: no end-of-image marker (FF D9) after the last scan",
            ),
        )));
    }
    let image = reader.decode().map_err(decode_error)?;
    // `DynamicImage` methods are compiled inside `image` (optimised even in dev builds);
    // the generic `imageops::resize` would be compiled here, several times slower.
    let image = if (image.width(), image.height()) == (size, size) {
        image
    } else {
        image.resize_exact(size, size, FilterType::Triangle)
    };
    let rgb: RgbImage = image.to_rgb8();
    let mut png = Vec::new();
    // Fast deflate: about 8x quicker than the default level here, and no larger on these
    // photographic textures.
    PngEncoder::new_with_quality(
        Cursor::new(&mut png),
        CompressionType::Fast,
        PngFilter::Adaptive,
    )
    .write_image(rgb.as_raw(), size, size, image::ExtendedColorType::Rgb8)
    .map_err(|source| AssetError::TextureEncode {
        path: png_path.to_path_buf(),
        source,
    })?;
    Ok(png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_z_becomes_body_y_and_scan_y_becomes_body_minus_z() {
        let mut mesh = Mesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [0.0, 0.0, 3.0],
            ],
            uvs: vec![],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        };
        let volume = mesh.signed_volume();
        scan_to_body(&mut mesh);
        // Before centring: (1,0,0) -> (1,0,0), (0,2,0) -> (0,0,-2), (0,0,3) -> (0,3,0);
        // the bbox [0,1]x[0,3]x[-2,0] has centre (0.5, 1.5, -1).
        assert_eq!(mesh.positions[1], [0.5, -1.5, 1.0]);
        assert_eq!(mesh.positions[2], [-0.5, -1.5, -1.0]);
        assert_eq!(mesh.positions[3], [-0.5, 1.5, 1.0]);
        assert!(
            (mesh.signed_volume() - volume).abs() < 1e-15,
            "a rotation keeps the winding"
        );
    }

    #[test]
    fn texture_size_is_validated() {
        for size in [0, 16385] {
            let err = validate(&ImportOptions { texture_size: size }).unwrap_err();
            assert!(err.to_string().contains("texture_size"), "{err}");
        }
        assert!(validate(&ImportOptions::default()).is_ok());
    }
}
