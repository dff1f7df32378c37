//! The native `.smg` data set file: a fixed header followed by a bincode payload.
//!
//! ```text
//! offset  size  field
//!      0     8  magic  b"SMGDATA\0"
//!      8     4  format version (u32 LE) = 1
//!     12     8  samples      (u64 LE)
//!     20     8  frames       (u64 LE)
//!     28     8  nodes        (u64 LE)
//!     36     8  state_dims   (u64 LE)
//!     44     8  action_dims  (u64 LE)
//!     52     8  flags        (u64 LE; bit 0: has edges, bit 1: normalised units)
//!     60     8  payload length in bytes (u64 LE)
//!     68     8  FNV-1a 64 checksum of the payload (u64 LE)
//!     76     …  payload: bincode 2 (standard config, serde) of the data set
//! ```
//!
//! Files are written to a temporary file in the same directory, flushed to disk and renamed
//! into place, so readers never see a partial file. Loading checks magic, version, length,
//! checksum, the header against the payload, decodes with a bound on the memory a length
//! written in the payload may reserve (a crafted file cannot make it abort), and re-validates
//! the data set; each failure is a distinct [`DataError`] naming the file.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, DatasetParts, Dims, Quantity, SampleMeta, Units};
use crate::error::{DataError, Result};
use crate::normalise::Normalisation;

/// The magic bytes of a `.smg` data set file.
pub const MAGIC: [u8; 8] = *b"SMGDATA\0";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Size of the fixed header in bytes.
pub const HEADER_LEN: usize = 76;

/// FNV-1a 64-bit hash (the payload checksum).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Decodes a bincode payload (standard configuration, serde) with a bound on the memory the
/// decoder may reserve for what the payload announces.
///
/// bincode reserves a string's bytes before reading them, so an unchecked length written into a
/// crafted file (one whose checksum was recomputed) would make it ask for terabytes and abort
/// the process. Its limit counts the in-memory size of everything decoded; a valid payload
/// decodes to at most 8 bytes per byte it holds (a one-byte varint becomes a `u64`), so a limit
/// of 8 × its length refuses nothing valid. The limit is a type parameter of bincode's
/// configuration, so it is taken from a ladder of powers of four: whatever a crafted length
/// announces, at most 32 × the payload's size is reserved (as untouched virtual memory, freed
/// when the read fails).
fn decode_bounded<T: serde::de::DeserializeOwned>(
    payload: &[u8],
) -> std::result::Result<(T, usize), bincode::error::DecodeError> {
    let need = payload.len().saturating_mul(8);
    macro_rules! ladder {
        ($($k:literal)*) => {
            $(
                if need <= 1usize << $k {
                    let config = bincode::config::standard().with_limit::<{ 1usize << $k }>();
                    return bincode::serde::decode_from_slice(payload, config);
                }
            )*
        };
    }
    ladder!(12 14 16 18 20 22 24 26 28 30 32 34 36 38 40 42 44 46 48 50 52 54 56 58 60 62);
    Err(bincode::error::DecodeError::LimitExceeded)
}

#[derive(Serialize)]
struct WireRef<'a> {
    dims: Dims,
    quantities: &'a [Quantity],
    state: &'a [f32],
    actions: &'a [f32],
    edges: Option<&'a [u8]>,
    mask: &'a [bool],
    meta: &'a [SampleMeta],
    normalisation: Option<&'a Normalisation>,
    units: Units,
}

#[derive(Deserialize)]
struct WireOwned {
    dims: Dims,
    quantities: Vec<Quantity>,
    state: Vec<f32>,
    actions: Vec<f32>,
    edges: Option<Vec<u8>>,
    mask: Vec<bool>,
    meta: Vec<SampleMeta>,
    normalisation: Option<Normalisation>,
    units: Units,
}

impl Serialize for Dataset {
    fn serialize<S: serde::Serializer>(
        &self,
        serializer: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        WireRef {
            dims: self.dims(),
            quantities: self.quantities(),
            state: self.state(),
            actions: self.actions(),
            edges: self.edges(),
            mask: self.mask(),
            meta: self.meta(),
            normalisation: self.normalisation(),
            units: self.units(),
        }
        .serialize(serializer)
    }
}

/// Deserialisation validates: an invalid data set is a deserialisation error.
impl<'de> Deserialize<'de> for Dataset {
    fn deserialize<D: serde::Deserializer<'de>>(
        deserializer: D,
    ) -> std::result::Result<Self, D::Error> {
        let w = WireOwned::deserialize(deserializer)?;
        Dataset::from_parts(DatasetParts {
            dims: w.dims,
            quantities: w.quantities,
            state: w.state,
            actions: w.actions,
            edges: w.edges,
            mask: Some(w.mask),
            meta: w.meta,
            normalisation: w.normalisation,
            units: w.units,
        })
        .map_err(serde::de::Error::custom)
    }
}

fn header_fields(d: &Dims, flags: u64) -> [u64; 6] {
    [
        d.samples as u64,
        d.frames as u64,
        d.nodes as u64,
        d.state_dims as u64,
        d.action_dims as u64,
        flags,
    ]
}

fn flags_of(ds: &Dataset) -> u64 {
    u64::from(ds.edges().is_some()) | (u64::from(ds.units() == Units::Normalised) << 1)
}

const FIELD_NAMES: [&str; 6] = [
    "samples",
    "frames",
    "nodes",
    "state_dims",
    "action_dims",
    "flags",
];

impl Dataset {
    /// The file contents (header + payload) of this data set.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let payload =
            bincode::serde::encode_to_vec(self, bincode::config::standard()).map_err(|e| {
                DataError::Codec {
                    path: PathBuf::from("<memory>"),
                    action: "encode",
                    message: e.to_string(),
                }
            })?;
        let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        for v in header_fields(&self.dims(), flags_of(self)) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&fnv1a64(&payload).to_le_bytes());
        out.extend_from_slice(&payload);
        Ok(out)
    }

    /// Parses file contents; `path` is only used in error messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Dataset> {
        let p = || path.to_path_buf();
        if bytes.len() < HEADER_LEN {
            // Report a foreign file as such, even if it is short.
            if bytes.len() >= MAGIC.len() && bytes[..MAGIC.len()] != MAGIC {
                return Err(DataError::BadMagic {
                    path: p(),
                    found: bytes[..MAGIC.len()].to_vec(),
                    expected: MAGIC.to_vec(),
                });
            }
            return Err(DataError::Truncated {
                path: p(),
                what: "header",
                expected: HEADER_LEN as u64,
                found: bytes.len() as u64,
            });
        }
        if bytes[..8] != MAGIC {
            return Err(DataError::BadMagic {
                path: p(),
                found: bytes[..8].to_vec(),
                expected: MAGIC.to_vec(),
            });
        }
        let u64_at = |off: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[off..off + 8]);
            u64::from_le_bytes(b)
        };
        let mut vb = [0u8; 4];
        vb.copy_from_slice(&bytes[8..12]);
        let version = u32::from_le_bytes(vb);
        if version != FORMAT_VERSION {
            return Err(DataError::UnsupportedVersion {
                path: p(),
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let header: Vec<u64> = (0..6).map(|k| u64_at(12 + 8 * k)).collect();
        let payload_len = u64_at(60);
        let checksum = u64_at(68);
        let available = (bytes.len() - HEADER_LEN) as u64;
        if available < payload_len {
            return Err(DataError::Truncated {
                path: p(),
                what: "payload",
                expected: payload_len,
                found: available,
            });
        }
        if available > payload_len {
            return Err(DataError::TrailingBytes {
                path: p(),
                found: available - payload_len,
            });
        }
        let payload = &bytes[HEADER_LEN..];
        let found = fnv1a64(payload);
        if found != checksum {
            return Err(DataError::ChecksumMismatch {
                path: p(),
                expected: checksum,
                found,
            });
        }
        let (wire, used): (WireOwned, usize) =
            decode_bounded(payload).map_err(|e| DataError::Codec {
                path: p(),
                action: "decode",
                message: e.to_string(),
            })?;
        if used != payload.len() {
            return Err(DataError::TrailingBytes {
                path: p(),
                found: (payload.len() - used) as u64,
            });
        }
        let ds = Dataset::from_parts(DatasetParts {
            dims: wire.dims,
            quantities: wire.quantities,
            state: wire.state,
            actions: wire.actions,
            edges: wire.edges,
            mask: Some(wire.mask),
            meta: wire.meta,
            normalisation: wire.normalisation,
            units: wire.units,
        })
        .map_err(|e| DataError::InvalidFile {
            path: p(),
            cause: Box::new(e),
        })?;
        let actual = header_fields(&ds.dims(), flags_of(&ds));
        for k in 0..6 {
            if actual[k] != header[k] {
                return Err(DataError::HeaderMismatch {
                    path: p(),
                    field: FIELD_NAMES[k],
                    header: header[k],
                    payload: actual[k],
                });
            }
        }
        Ok(ds)
    }

    /// Writes the data set to `path` atomically (temporary file + rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        write_atomic(path, |f| f.write_all(&bytes))
    }

    /// Reads and validates a data set written by [`Dataset::save`].
    pub fn load(path: &Path) -> Result<Dataset> {
        let bytes = fs::read(path).map_err(|cause| DataError::Io {
            action: "reading",
            path: path.to_path_buf(),
            cause,
        })?;
        Dataset::from_bytes(&bytes, path)
    }
}

/// Per-process count of [`write_atomic`]'s temporary files (part of their names).
static TEMP_COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Writes a file atomically: `write` fills a temporary file next to `path`, which is then
/// flushed to disk and renamed onto `path`, and the directory is synced (best effort). On
/// failure the temporary file is removed and `path` is untouched.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<fs::File>) -> std::io::Result<()>,
) -> Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| DataError::InvalidArgument {
            field: "path",
            expected: "a file path".into(),
            found: path.display().to_string(),
        })?
        .to_string_lossy()
        .into_owned();
    let io_err = |action: &'static str, p: &Path| {
        let p = p.to_path_buf();
        move |cause| DataError::Io {
            action,
            path: p,
            cause,
        }
    };
    // Unique per process and call, so concurrent writers never share a temporary file, and a
    // new file only (never through a link or into an existing file at that name): a name
    // left by a killed process with the same pid is skipped. The temporary file is removed
    // on failure only if this call created it.
    let mut attempt = 0;
    let (tmp, file) = loop {
        let n = TEMP_COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = path.with_file_name(format!(".{name}.tmp-{}-{n}", std::process::id()));
        match fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => break (tmp, f),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 64 => {
                attempt += 1;
            }
            Err(e) => return Err(io_err("creating", &tmp)(e)),
        }
    };
    let result = (|| {
        let mut w = std::io::BufWriter::new(file);
        write(&mut w).map_err(io_err("writing", &tmp))?;
        let file = w
            .into_inner()
            .map_err(|e| io_err("writing", &tmp)(e.into_error()))?;
        file.sync_all().map_err(io_err("syncing", &tmp))?;
        fs::rename(&tmp, path).map_err(io_err("renaming temporary file onto", path))?;
        // The rename itself to disk, so that after a power loss the new file is there rather
        // than the old one. Best effort: a file system that cannot sync a directory has still
        // made the rename, which is what atomicity needs.
        #[cfg(unix)]
        if let Some(dir) = tmp.parent()
            && let Ok(d) = fs::File::open(if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            })
        {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Temporary names left by a killed process with this pid (the counter restarts in every
    /// process) are skipped, not an error: create_new refuses them, the write takes the next.
    #[test]
    fn stale_temporary_names_are_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        let n = TEMP_COUNTER.load(std::sync::atomic::Ordering::Relaxed);
        for k in n..n + 40 {
            let stale = dir
                .path()
                .join(format!(".out.bin.tmp-{}-{k}", std::process::id()));
            fs::write(stale, b"cut off").unwrap();
        }
        write_atomic(&path, |w| std::io::Write::write_all(w, b"new")).unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"new");
    }
    use crate::dataset::Quantity;
    use std::collections::BTreeMap;

    fn sample_set() -> Dataset {
        let dims = Dims {
            samples: 3,
            frames: 5,
            nodes: 3,
            state_dims: 2,
            action_dims: 2,
        };
        let mut meta = vec![SampleMeta::default(); 3];
        meta[1] = SampleMeta {
            configuration: "4f-c07".into(),
            material: "silicone".into(),
            motion: "sine".into(),
            seed: Some(42),
            extra: BTreeMap::from([("note".to_string(), "ü ✓".to_string())]),
        };
        let mut ds = Dataset::from_parts(DatasetParts {
            dims,
            quantities: vec![
                Quantity::new("position", 1, "mm"),
                Quantity::new("velocity", 1, "mm/s"),
            ],
            state: (0..dims.state_len())
                .map(|i| (i as f32).sin() * 7.5)
                .collect(),
            actions: (0..dims.actions_len()).map(|i| i as f32 / 3.0).collect(),
            edges: Some(
                (0..dims.edges_len())
                    .map(|i| {
                        let (r, c) = ((i % 9) / 3, i % 3);
                        u8::from(r != c && (r + c) % 2 == 1)
                    })
                    .collect(),
            ),
            mask: Some(vec![true; 9]),
            meta,
            ..DatasetParts::default()
        })
        .unwrap();
        ds.fit_normalisation().unwrap();
        ds
    }

    #[test]
    fn round_trip_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("set.smg");
        let ds = sample_set();
        ds.save(&path).unwrap();
        let back = Dataset::load(&path).unwrap();
        assert_eq!(back, ds);
        // Normalised sets round-trip too.
        let norm = ds.to_normalised().unwrap();
        norm.save(&path).unwrap();
        assert_eq!(Dataset::load(&path).unwrap(), norm);
        // No temporary file is left behind.
        let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn truncated_files_are_rejected_at_every_length() {
        let bytes = sample_set().to_bytes().unwrap();
        let path = Path::new("cut.smg");
        for len in [
            0,
            5,
            8,
            40,
            HEADER_LEN - 1,
            HEADER_LEN,
            HEADER_LEN + 10,
            bytes.len() - 1,
        ] {
            match Dataset::from_bytes(&bytes[..len], path) {
                Err(DataError::Truncated { what, .. }) => {
                    assert_eq!(
                        what,
                        if len < HEADER_LEN {
                            "header"
                        } else {
                            "payload"
                        }
                    )
                }
                other => panic!("length {len}: {other:?}"),
            }
        }
        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(
            Dataset::from_bytes(&long, path),
            Err(DataError::TrailingBytes { found: 1, .. })
        ));
    }

    #[test]
    fn corrupted_files_are_rejected() {
        let bytes = sample_set().to_bytes().unwrap();
        let path = Path::new("bad.smg");
        // Flip one payload byte anywhere: the checksum catches it.
        for pos in [
            HEADER_LEN,
            HEADER_LEN + 17,
            bytes.len() / 2,
            bytes.len() - 1,
        ] {
            let mut b = bytes.clone();
            b[pos] ^= 0x40;
            assert!(
                matches!(
                    Dataset::from_bytes(&b, path),
                    Err(DataError::ChecksumMismatch { .. })
                ),
                "byte {pos}"
            );
        }
        let mut b = bytes.clone();
        b[0] = b'X';
        let err = Dataset::from_bytes(&b, path).unwrap_err();
        assert!(matches!(err, DataError::BadMagic { .. }));
        assert!(err.to_string().contains("bad.smg"));
        let mut b = bytes.clone();
        b[8..12].copy_from_slice(&7u32.to_le_bytes());
        let err = Dataset::from_bytes(&b, path).unwrap_err();
        assert!(matches!(
            err,
            DataError::UnsupportedVersion {
                found: 7,
                supported: 1,
                ..
            }
        ));
        assert!(err.to_string().contains("version 7"));
        // Header that lies about the shape.
        let mut b = bytes.clone();
        b[28..36].copy_from_slice(&4u64.to_le_bytes());
        assert!(matches!(
            Dataset::from_bytes(&b, path),
            Err(DataError::HeaderMismatch {
                field: "nodes",
                header: 4,
                payload: 3,
                ..
            })
        ));
        // A consistent file whose payload is garbage: decode error, not a panic.
        let mut b = bytes[..HEADER_LEN].to_vec();
        let junk = vec![0xffu8; 64];
        b[60..68].copy_from_slice(&(junk.len() as u64).to_le_bytes());
        b[68..76].copy_from_slice(&fnv1a64(&junk).to_le_bytes());
        b.extend_from_slice(&junk);
        assert!(matches!(
            Dataset::from_bytes(&b, path),
            Err(DataError::Codec {
                action: "decode",
                ..
            })
        ));
        // A file that is not a data set at all.
        assert!(matches!(
            Dataset::from_bytes(b"\x93NUMPY\x01\x00 just some other file", path),
            Err(DataError::BadMagic { .. })
        ));
    }

    /// Replaces the one-byte length before the first `needle` in the payload with `len` as
    /// bincode's 9-byte varint, and re-seals the header (length and checksum).
    fn with_string_length(bytes: &[u8], needle: &[u8], len: u64) -> Vec<u8> {
        let payload = &bytes[HEADER_LEN..];
        let at = payload
            .windows(needle.len() + 1)
            .position(|w| w[0] as usize == needle.len() && &w[1..] == needle)
            .expect("the needle is a length-prefixed string of the payload");
        let mut crafted = payload[..at].to_vec();
        crafted.push(0xfd);
        crafted.extend_from_slice(&len.to_le_bytes());
        crafted.extend_from_slice(&payload[at + 1..]);
        let mut out = bytes[..HEADER_LEN].to_vec();
        out[60..68].copy_from_slice(&(crafted.len() as u64).to_le_bytes());
        out[68..76].copy_from_slice(&fnv1a64(&crafted).to_le_bytes());
        out.extend_from_slice(&crafted);
        out
    }

    #[test]
    fn a_crafted_string_length_is_refused_without_reserving_it() {
        let ds = sample_set();
        let bytes = ds.to_bytes().unwrap();
        // Sanity: with its own length the crafted file is the original one.
        assert_eq!(
            Dataset::from_bytes(&with_string_length(&bytes, b"velocity", 8), Path::new("x"))
                .unwrap(),
            ds
        );
        // A terabyte announced for a quantity's name, and one for a motion's name: without the
        // decoder's limit bincode would ask the allocator for it and abort the process.
        for needle in [&b"velocity"[..], b"sine"] {
            for len in [1u64 << 40, u64::MAX >> 1, 10_000] {
                let crafted = with_string_length(&bytes, needle, len);
                match Dataset::from_bytes(&crafted, Path::new("crafted.smg")) {
                    Err(e @ DataError::Codec { .. }) => {
                        assert!(e.to_string().contains("crafted.smg"), "{e}")
                    }
                    other => panic!("{len}: {other:?}"),
                }
            }
        }
    }

    #[test]
    fn invalid_payloads_are_rejected_on_load() {
        // Encode a payload that decodes but breaks an invariant (self-loop).
        let ds = sample_set();
        let mut edges = ds.edges().unwrap().to_vec();
        edges[0] = 1;
        let wire = WireRef {
            dims: ds.dims(),
            quantities: ds.quantities(),
            state: ds.state(),
            actions: ds.actions(),
            edges: Some(&edges),
            mask: ds.mask(),
            meta: ds.meta(),
            normalisation: ds.normalisation(),
            units: ds.units(),
        };
        let payload = bincode::serde::encode_to_vec(&wire, bincode::config::standard()).unwrap();
        let mut bytes = ds.to_bytes().unwrap()[..HEADER_LEN].to_vec();
        bytes[60..68].copy_from_slice(&(payload.len() as u64).to_le_bytes());
        bytes[68..76].copy_from_slice(&fnv1a64(&payload).to_le_bytes());
        bytes.extend_from_slice(&payload);
        match Dataset::from_bytes(&bytes, Path::new("loop.smg")) {
            Err(DataError::InvalidFile { cause, .. }) => {
                assert!(matches!(
                    *cause,
                    DataError::EdgeDiagonal {
                        sample: 0,
                        node: 0,
                        ..
                    }
                ))
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn missing_file_names_the_path() {
        let err = Dataset::load(Path::new("/nonexistent/dir/x.smg")).unwrap_err();
        assert!(matches!(
            err,
            DataError::Io {
                action: "reading",
                ..
            }
        ));
        assert!(err.to_string().contains("/nonexistent/dir/x.smg"));
    }
}
