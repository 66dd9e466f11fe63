//! The memory of learned models and its file format.
//!
//! # File format, version 1
//!
//! A model file is a 24-byte header followed by a binary payload; all integers and
//! floats are little-endian, floats are IEEE-754 doubles written bit for bit (so a
//! save/load round trip is exact).
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `TBSLMMDL` |
//! | 8 | 4 | format version, u32 (= 1) |
//! | 12 | 8 | payload length in bytes, u64 |
//! | 20 | 4 | CRC-32 (IEEE, `crc32fast`) of the payload, u32 |
//! | 24 | n | payload |
//!
//! Payload: u32 object count; then per object, in memory order: u32 id length, the id
//! (UTF-8), `p_first` (3 f64), u32 point count, then per point: location (3 f64), pose
//! vectors (9 f64, rows n, d1, d2), a flag byte (bit 0 `pose_fully_defined`, bit 1 hsv
//! present, bit 2 log curvatures present; other bits zero), hsv (3 f64) if present, log
//! curvatures (2 f64) if present. The k-d trees are rebuilt on load.
//!
//! Saving writes a temporary file in the target directory, syncs it and renames it over
//! the target, so a crash never leaves a half-written model file.

use std::path::{Path, PathBuf};

use cmp_messages::{PoseVectors, Rot3, Vec3};
use thiserror::Error;

use crate::config::LearnerConfig;
use crate::model::{observation_in_model, ObjectModel};
use crate::observation::FeatureObservation;

const MAGIC: &[u8; 8] = b"TBSLMMDL";
/// The model file format version this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;
const HEADER_LEN: usize = 24;

/// Why a model file could not be saved or loaded.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The file system failed.
    #[error("model file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file does not start with the model-file magic.
    #[error("model file {path} is not a learning-module model file (bad magic)")]
    BadMagic {
        /// The file.
        path: PathBuf,
    },
    /// The file was written in a different format version.
    #[error("model file {path} has format version {found}; this build reads version {supported}")]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// The version this build reads.
        supported: u32,
    },
    /// The file is shorter or longer than its header says.
    #[error("model file {path} is truncated or has trailing bytes: header says {expected} bytes, file has {found}")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Bytes the header announces (header included).
        expected: u64,
        /// Bytes present.
        found: u64,
    },
    /// The payload does not match its checksum: the file is corrupt.
    #[error("model file {path} is corrupt: CRC-32 {computed:#010x} does not match stored {stored:#010x}")]
    ChecksumMismatch {
        /// The file.
        path: PathBuf,
        /// The checksum in the header.
        stored: u32,
        /// The checksum of the payload read.
        computed: u32,
    },
    /// The payload passed the checksum but does not decode (a writer bug).
    #[error("model file {path}: malformed payload at byte {offset}: {what}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// Payload offset of the problem.
        offset: usize,
        /// What was wrong.
        what: String,
    },
    /// Two models with one id.
    #[error("model file {path}: object '{id}' appears twice")]
    DuplicateObject {
        /// The file.
        path: PathBuf,
        /// The object id.
        id: String,
    },
}

/// All learned object models, in memory order (the order objects were first learned;
/// ALGORITHM.md 4.4 visits objects in this order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelStore {
    models: Vec<ObjectModel>,
}

impl ModelStore {
    /// An empty memory.
    pub fn new() -> Self {
        Self::default()
    }

    /// The models in memory order.
    pub fn models(&self) -> &[ObjectModel] {
        &self.models
    }

    /// The model of `id`.
    pub fn get(&self, id: &str) -> Option<&ObjectModel> {
        self.models.iter().find(|m| m.id() == id)
    }

    /// Object ids in memory order.
    pub fn object_ids(&self) -> impl Iterator<Item = &str> {
        self.models.iter().map(|m| m.id())
    }

    /// Number of objects.
    pub fn len(&self) -> usize {
        self.models.len()
    }

    /// True when nothing has been learned.
    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }

    /// Adds or replaces a whole model (e.g. a synthetic one).
    pub fn insert(&mut self, model: ObjectModel) {
        match self.models.iter_mut().find(|m| m.id() == model.id()) {
            Some(slot) => *slot = model,
            None => self.models.push(model),
        }
    }

    /// Supervised learning from one episode (ALGORITHM.md 3.2 to 3.5): maps the
    /// body-frame `observations` of `object`, placed at `(body_from_model, position)`,
    /// into the model frame, and builds a new model or extends the existing one. The
    /// transform is applied in every episode, the first included (3.2: Monty's raw first
    /// episode is a quirk). Returns the number of points added.
    pub fn learn_episode(
        &mut self,
        config: &LearnerConfig,
        object: &str,
        body_from_model: &Rot3,
        position: &Vec3,
        observations: &[FeatureObservation],
    ) -> usize {
        self.learn_episode_counted(
            config,
            object,
            body_from_model,
            position,
            observations,
            None,
        )
    }

    /// [`Self::learn_episode`], adding its operations to `flops` when given (8.10): per
    /// observation the map into the model frame (the offset and its rotation, 21; the
    /// pose vectors' rotation, 45), then [`ObjectModel::extend_counted`].
    pub fn learn_episode_counted(
        &mut self,
        config: &LearnerConfig,
        object: &str,
        body_from_model: &Rot3,
        position: &Vec3,
        observations: &[FeatureObservation],
        mut flops: Option<&mut cmp_messages::flops::Flops>,
    ) -> usize {
        if let Some(f) = flops.as_deref_mut() {
            f.learning += 66 * observations.len() as u64;
        }
        let index = match self.models.iter().position(|m| m.id() == object) {
            Some(i) => i,
            None => {
                self.models.push(ObjectModel::new(object, *position));
                self.models.len() - 1
            }
        };
        let model = &mut self.models[index];
        let first_position = model.first_position();
        let in_model: Vec<FeatureObservation> = observations
            .iter()
            .map(|o| observation_in_model(o, body_from_model, position, &first_position))
            .collect();
        model.extend_counted(&in_model, config, flops)
    }

    /// The file bytes of this memory (format above).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut payload = Vec::new();
        put_u32(&mut payload, self.models.len() as u32);
        for m in &self.models {
            put_u32(&mut payload, m.id().len() as u32);
            payload.extend_from_slice(m.id().as_bytes());
            put_f64s(&mut payload, m.first_position().as_slice());
            put_u32(&mut payload, m.len() as u32);
            for i in 0..m.len() {
                let p = m.point(i);
                put_f64s(&mut payload, p.location.as_slice());
                let rows: [[f64; 3]; 3] = p.pose_vectors.into();
                for row in rows {
                    put_f64s(&mut payload, &row);
                }
                let flags = u8::from(p.pose_fully_defined)
                    | (u8::from(p.hsv.is_some()) << 1)
                    | (u8::from(p.principal_curvatures_log.is_some()) << 2);
                payload.push(flags);
                if let Some(h) = p.hsv {
                    put_f64s(&mut payload, &h);
                }
                if let Some(c) = p.principal_curvatures_log {
                    put_f64s(&mut payload, &c);
                }
            }
        }
        framed(&payload)
    }

    /// Decodes file bytes; `path` only names the source in errors. Never panics.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, StoreError> {
        let payload = checked_payload(bytes, path)?;
        let mut r = Reader {
            bytes: payload,
            pos: 0,
            path,
        };
        let count = r.u32()?;
        let mut store = ModelStore::new();
        for _ in 0..count {
            let id = r.object_id()?;
            if store.get(&id).is_some() {
                return Err(StoreError::DuplicateObject {
                    path: path.to_path_buf(),
                    id,
                });
            }
            let first_position = Vec3::from(r.f64s::<3>()?);
            let points = r.points()?;
            store
                .models
                .push(ObjectModel::from_points(id, first_position, &points));
        }
        if r.pos != payload.len() {
            return Err(r.malformed_at(r.pos, "trailing bytes after the last object"));
        }
        Ok(store)
    }

    /// Saves atomically: a temporary file beside `path`, synced, then renamed over it.
    pub fn save(&self, path: &Path) -> Result<(), StoreError> {
        let io = |source| StoreError::Io {
            path: path.to_path_buf(),
            source,
        };
        safe_write::write_atomic(path, &self.to_bytes()).map_err(io)
    }

    /// Loads a file written by [`Self::save`]; truncated, corrupt and wrong-version files
    /// give an error naming the file.
    pub fn load(path: &Path) -> Result<Self, StoreError> {
        let bytes = std::fs::read(path).map_err(|source| StoreError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }
}

/// `payload` framed as a whole file: the header (magic, version, length, checksum of
/// the payload), then the payload.
fn framed(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(MAGIC);
    put_u32(&mut out, FORMAT_VERSION);
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    put_u32(&mut out, crc32fast::hash(payload));
    out.extend_from_slice(payload);
    out
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_f64s(out: &mut Vec<u8>, values: &[f64]) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// The payload of file `bytes` (see the module docs) after checking the header, in
/// this order: magic, length of the header itself, format version, total length and
/// checksum; `path` only names the source in errors.
fn checked_payload<'a>(bytes: &'a [u8], path: &Path) -> Result<&'a [u8], StoreError> {
    let path_buf = || path.to_path_buf();
    if bytes.len() < 8 || &bytes[..8] != MAGIC {
        return Err(StoreError::BadMagic { path: path_buf() });
    }
    if bytes.len() < HEADER_LEN {
        return Err(StoreError::Truncated {
            path: path_buf(),
            expected: HEADER_LEN as u64,
            found: bytes.len() as u64,
        });
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != FORMAT_VERSION {
        return Err(StoreError::UnsupportedVersion {
            path: path_buf(),
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&bytes[12..20]);
    let payload_len = u64::from_le_bytes(len_bytes);
    let expected = payload_len.saturating_add(HEADER_LEN as u64);
    if expected != bytes.len() as u64 {
        return Err(StoreError::Truncated {
            path: path_buf(),
            expected,
            found: bytes.len() as u64,
        });
    }
    let stored = u32::from_le_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
    let payload = &bytes[HEADER_LEN..];
    let computed = crc32fast::hash(payload);
    if computed != stored {
        return Err(StoreError::ChecksumMismatch {
            path: path_buf(),
            stored,
            computed,
        });
    }
    Ok(payload)
}

/// A bounds-checked cursor over the payload.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn malformed_at(&self, offset: usize, what: &str) -> StoreError {
        StoreError::Malformed {
            path: self.path.to_path_buf(),
            offset,
            what: what.to_owned(),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], StoreError> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.bytes.len());
        let Some(end) = end else {
            return Err(self.malformed_at(self.pos, &format!("needs {n} more bytes")));
        };
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u32(&mut self) -> Result<u32, StoreError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// An object's id: its u32 length, then the UTF-8 bytes.
    fn object_id(&mut self) -> Result<String, StoreError> {
        let id_len = self.u32()? as usize;
        let id_offset = self.pos;
        String::from_utf8(self.take(id_len)?.to_vec())
            .map_err(|_| self.malformed_at(id_offset, "object id is not UTF-8"))
    }

    /// An object's points: the u32 count, then each point.
    fn points(&mut self) -> Result<Vec<FeatureObservation>, StoreError> {
        let n = self.u32()? as usize;
        // A point takes at least 97 bytes: no more can fit in the payload.
        let mut points = Vec::with_capacity(n.min(self.bytes.len() / 97));
        for _ in 0..n {
            points.push(self.point()?);
        }
        Ok(points)
    }

    /// One point: location, pose vectors, the flag byte and the optional features.
    fn point(&mut self) -> Result<FeatureObservation, StoreError> {
        let location = Vec3::from(self.f64s::<3>()?);
        let rows = [self.f64s::<3>()?, self.f64s::<3>()?, self.f64s::<3>()?];
        let flag_offset = self.pos;
        let flags = self.take(1)?[0];
        if flags & !0b111 != 0 {
            return Err(self.malformed_at(flag_offset, "unknown point flag bits"));
        }
        let hsv = if flags & 0b010 != 0 {
            Some(self.f64s::<3>()?)
        } else {
            None
        };
        let principal_curvatures_log = if flags & 0b100 != 0 {
            Some(self.f64s::<2>()?)
        } else {
            None
        };
        Ok(FeatureObservation {
            location,
            pose_vectors: PoseVectors::from(rows),
            pose_fully_defined: flags & 1 != 0,
            hsv,
            principal_curvatures_log,
        })
    }

    fn f64s<const N: usize>(&mut self) -> Result<[f64; N], StoreError> {
        let mut out = [0.0; N];
        for v in &mut out {
            let offset = self.pos;
            let b = self.take(8)?;
            let mut a = [0u8; 8];
            a.copy_from_slice(b);
            *v = f64::from_le_bytes(a);
            // Learning never stores NaN or infinity: such a value is damage.
            if !v.is_finite() {
                return Err(self.malformed_at(offset, &format!("{v} is not a finite number")));
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn store() -> ModelStore {
        let mut s = ModelStore::new();
        let pts: Vec<FeatureObservation> = (0..50)
            .map(|i| {
                let t = i as f64 * 0.1;
                let n = Vec3::new(t.cos(), t.sin(), 0.0);
                FeatureObservation {
                    location: n * 0.03 + Vec3::new(0.0, 0.0, 0.001 * i as f64),
                    pose_vectors: PoseVectors::new(n, Vec3::z(), n.cross(&Vec3::z())),
                    pose_fully_defined: i % 3 != 0,
                    hsv: (i % 5 != 0).then_some([0.1 * t, 0.5, 0.25]),
                    principal_curvatures_log: (i % 7 != 0).then_some([0.0, -3.5]),
                }
            })
            .collect();
        s.insert(ObjectModel::from_points(
            "ring",
            Vec3::new(0.0, 1.5, 0.0),
            &pts,
        ));
        s.insert(ObjectModel::from_points("half", Vec3::zeros(), &pts[..20]));
        s
    }

    #[test]
    fn bytes_round_trip_exactly() {
        let s = store();
        let back = ModelStore::from_bytes(&s.to_bytes(), Path::new("mem")).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn every_flipped_byte_and_every_truncation_is_an_error() {
        let bytes = store().to_bytes();
        for i in 0..bytes.len() {
            let mut b = bytes.clone();
            b[i] ^= 0x10;
            assert!(
                ModelStore::from_bytes(&b, Path::new("x")).is_err(),
                "flip at {i}"
            );
        }
        for len in 0..bytes.len() {
            let err = ModelStore::from_bytes(&bytes[..len], Path::new("x")).unwrap_err();
            assert!(
                matches!(
                    err,
                    StoreError::BadMagic { .. } | StoreError::Truncated { .. }
                ),
                "{len}: {err}"
            );
        }
        let mut wrong_version = bytes.clone();
        wrong_version[8] = 2;
        let err = ModelStore::from_bytes(&wrong_version, Path::new("m.lmm")).unwrap_err();
        assert!(
            err.to_string().contains("m.lmm has format version 2"),
            "{err}"
        );
    }

    #[test]
    fn save_is_atomic_and_load_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("models.lmm");
        let s = store();
        s.save(&path).unwrap();
        s.save(&path).unwrap(); // overwrite through rename
        assert_eq!(ModelStore::load(&path).unwrap(), s);
        let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "no temporary file left behind");
        let missing = dir.path().join("missing.lmm");
        assert!(ModelStore::load(&missing)
            .unwrap_err()
            .to_string()
            .contains("missing.lmm"));
    }

    /// A checkpoint: the models of one object, as training writes after each object.
    fn checkpoint() -> ModelStore {
        let mut s = store();
        s.models.truncate(1);
        assert_eq!(s.len(), 1);
        s
    }

    fn finite(store: &ModelStore) -> bool {
        store.models().iter().all(|m| {
            m.first_position().iter().all(|x| x.is_finite())
                && (0..m.len()).map(|i| m.point(i)).all(|p| {
                    p.location.iter().all(|x| x.is_finite())
                        && p.hsv.is_none_or(|h| h.iter().all(|x| x.is_finite()))
                        && p.principal_curvatures_log
                            .is_none_or(|c| c.iter().all(|x| x.is_finite()))
                })
        })
    }

    proptest::proptest! {
        #![proptest_config(byte_mutations::config())]

        /// Issue 22: model files and training checkpoints (the same format) on arbitrary
        /// bytes and damaged valid files: an error or a store of finite values, no panic.
        #[test]
        fn model_files_and_checkpoints_never_panic(
            bytes in byte_mutations::damaged(vec![store().to_bytes(), checkpoint().to_bytes()])
        ) {
            if let Ok(loaded) = ModelStore::from_bytes(&bytes, Path::new("m.tbsm")) {
                proptest::prop_assert!(finite(&loaded));
            }
        }

        /// The same past the checksum: damage inside a correctly framed payload.
        #[test]
        fn damaged_payloads_never_panic(
            payload in byte_mutations::damaged(vec![
                store().to_bytes()[HEADER_LEN..].to_vec(),
                checkpoint().to_bytes()[HEADER_LEN..].to_vec(),
            ])
        ) {
            if let Ok(loaded) = ModelStore::from_bytes(&framed(&payload), Path::new("m.tbsm")) {
                proptest::prop_assert!(finite(&loaded));
                // What loads saves to the same bytes.
                proptest::prop_assert_eq!(loaded.to_bytes(), framed(&payload));
            }
        }
    }
}
