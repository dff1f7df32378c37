//! Files of a run: atomic writes, JSON records with a header, and configuration keys.
//!
//! Every file the suite writes goes through [`write_atomic`] (temporary file, flush, rename), so
//! an interrupted run leaves either the old file or the new one, never a torn one. JSON records
//! written by [`write_record`] carry a `format` tag and a `key` (the hash of the configuration
//! that produced them); [`read_record`] returns `None` for a missing file or a record of another
//! key (stale), and an error for a corrupt one.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{ExpError, Result};

/// Format tag of every record written by this crate.
pub const RECORD_FORMAT: &str = "smg-experiments/record/v1";

/// Writes `bytes` to `path` atomically (creating parent directories).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(parent) = path.parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent).map_err(|e| ExpError::io("create directory", parent, e))?;
    }
    smg_data::native::write_atomic(path, |f| {
        use std::io::Write;
        f.write_all(bytes)
    })
    .map_err(|e| ExpError::io("write", path, e))
}

/// Canonical JSON of `value` (object keys sorted, as `serde_json` maps are ordered).
pub fn canonical_json<T: Serialize>(value: &T) -> Result<String> {
    let v = serde_json::to_value(value).map_err(|e| ExpError::Corrupt {
        path: "<configuration>".into(),
        message: format!("cannot serialise: {e}"),
    })?;
    Ok(v.to_string())
}

/// The 16-hex-digit key of a configuration: FNV-1a 64 of its canonical JSON.
pub fn config_key<T: Serialize>(value: &T) -> Result<String> {
    Ok(format!(
        "{:016x}",
        smg_data::native::fnv1a64(canonical_json(value)?.as_bytes())
    ))
}

#[derive(Serialize, serde::Deserialize)]
struct Record<T> {
    format: String,
    key: String,
    body: T,
}

/// Writes `body` as a JSON record stamped with `key`, atomically.
pub fn write_record<T: Serialize>(path: &Path, key: &str, body: &T) -> Result<()> {
    let rec = Record {
        format: RECORD_FORMAT.to_string(),
        key: key.to_string(),
        body,
    };
    let text =
        serde_json::to_string_pretty(&rec).map_err(|e| ExpError::io("serialise", path, e))?;
    write_atomic(path, text.as_bytes())
}

/// Reads a record: `Ok(None)` if the file does not exist or was written for another key.
pub fn read_record<T: DeserializeOwned>(path: &Path, key: &str) -> Result<Option<T>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(ExpError::io("read", path, e)),
    };
    let rec: Record<serde_json::Value> =
        serde_json::from_str(&text).map_err(|e| ExpError::Corrupt {
            path: path.to_path_buf(),
            message: format!("not a record of this suite: {e}"),
        })?;
    if rec.format != RECORD_FORMAT {
        return Err(ExpError::Corrupt {
            path: path.to_path_buf(),
            message: format!("format `{}`, expected `{RECORD_FORMAT}`", rec.format),
        });
    }
    if rec.key != key {
        return Ok(None);
    }
    serde_json::from_value(rec.body)
        .map(Some)
        .map_err(|e| ExpError::Corrupt {
            path: path.to_path_buf(),
            message: format!("record body: {e}"),
        })
}

/// Writes a JSON value pretty-printed, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text =
        serde_json::to_string_pretty(value).map_err(|e| ExpError::io("serialise", path, e))?;
    write_atomic(path, format!("{text}\n").as_bytes())
}

/// The name of a results directory's lock file (in `<out>/<profile>/`).
pub const LOCK_FILE: &str = ".run.lock";

/// Exclusive use of a results directory (`<out>/<profile>`) by one run, for as long as the
/// value lives: an operating-system lock ([`std::fs::File::try_lock`]) on its
/// [`LOCK_FILE`], which the system releases when the process ends however it ends, so a
/// crashed or killed run never leaves the directory locked. The file also names the holder
/// (process id and host) for the message of a second run.
///
/// Two runs into one directory would train the same cells twice over and interleave their
/// checkpoint files; readers (`archive status`, `archive save`) do not lock, and a
/// `--report-only` pass takes the lock only when no run holds it (see
/// [`crate::runner::run_and_report`]).
///
/// On a file system that cannot lock (some network file systems), no lock is held and
/// [`DirLock::note`] says so: the lock is a safety net, and its absence does not stop a run.
#[derive(Debug)]
pub struct DirLock {
    _file: std::fs::File,
    note: Option<String>,
}

impl DirLock {
    /// Takes the lock of `dir` (created if missing), or [`ExpError::Busy`] naming the holder
    /// when another process has it. Never waits.
    pub fn acquire(dir: &Path) -> Result<Self> {
        Self::acquire_with_hint(dir, "")
    }

    /// [`DirLock::acquire`] whose [`ExpError::Busy`] carries `hint` (what the refused user can
    /// do meanwhile; empty, or starting with `; `).
    pub fn acquire_with_hint(dir: &Path, hint: &'static str) -> Result<Self> {
        Self::acquire_for(dir, hint, "")
    }

    /// [`DirLock::acquire_with_hint`] whose lock file also says what holds it (`purpose`,
    /// e.g. a short-lived reader), for the message of a refused run; empty for a run.
    pub fn acquire_for(dir: &Path, hint: &'static str, purpose: &str) -> Result<Self> {
        use std::io::{Read, Seek, Write};
        std::fs::create_dir_all(dir).map_err(|e| ExpError::io("create directory", dir, e))?;
        let path = dir.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| ExpError::io("open lock file", &path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let holder = text.trim();
                return Err(ExpError::Busy {
                    hint,
                    dir: dir.to_path_buf(),
                    lock: path,
                    holder: if holder.is_empty() {
                        "a process that has not written its id yet".into()
                    } else {
                        holder.chars().take(200).collect()
                    },
                });
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Ok(Self {
                    _file: file,
                    note: Some(format!(
                        "note: {} could not be locked ({e}), so nothing keeps a second run out \
                         of {}; make sure only one run uses it",
                        path.display(),
                        dir.display()
                    )),
                });
            }
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_default();
        let mut holder = if host.is_empty() {
            format!("process {}", std::process::id())
        } else {
            format!("process {} on {host}", std::process::id())
        };
        if !purpose.is_empty() {
            holder.push_str(&format!(", {purpose}"));
        }
        // Informative only: the lock is the system's, not the file's content.
        let _ = file
            .set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| file.write_all(holder.as_bytes()))
            .and_then(|()| file.flush());
        Ok(Self {
            _file: file,
            note: None,
        })
    }

    /// Why no lock is held although this value exists (the file system cannot lock), as a
    /// line for the user; `None` when the directory is locked.
    pub fn note(&self) -> Option<&str> {
        self.note.as_deref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_canonical_and_records_check_their_key() {
        let a = serde_json::json!({"b": 1, "a": [1, 2]});
        let b = serde_json::json!({"a": [1, 2], "b": 1});
        assert_eq!(config_key(&a).unwrap(), config_key(&b).unwrap());
        assert_ne!(
            config_key(&a).unwrap(),
            config_key(&serde_json::json!({"a": [2, 1], "b": 1})).unwrap()
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x/y.json");
        assert!(read_record::<u32>(&p, "k").unwrap().is_none());
        write_record(&p, "k", &7u32).unwrap();
        assert_eq!(read_record::<u32>(&p, "k").unwrap(), Some(7));
        assert_eq!(read_record::<u32>(&p, "other").unwrap(), None);
        std::fs::write(&p, "{ torn").unwrap();
        assert!(matches!(
            read_record::<u32>(&p, "k"),
            Err(ExpError::Corrupt { .. })
        ));
        // no temporary files are left behind
        let names: Vec<_> = std::fs::read_dir(p.parent().unwrap()).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn a_directory_lock_is_exclusive_names_its_holder_and_is_released_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("paper");
        let held = DirLock::acquire(&run).unwrap();
        assert_eq!(held.note(), None);
        // a second open file description conflicts, within one process too
        match DirLock::acquire(&run) {
            Err(ExpError::Busy {
                dir, lock, holder, ..
            }) => {
                assert_eq!(dir, run);
                assert_eq!(lock, run.join(LOCK_FILE));
                assert!(
                    holder.starts_with(&format!("process {}", std::process::id())),
                    "{holder}"
                );
            }
            other => panic!("{other:?}"),
        }
        let msg = DirLock::acquire(&run).unwrap_err().to_string();
        assert!(msg.contains("in use by another run"), "{msg}");
        let hinted = DirLock::acquire_with_hint(&run, "; or read it").unwrap_err();
        assert!(
            hinted.to_string().ends_with("stop it; or read it"),
            "{hinted}"
        );
        drop(held);
        let again = DirLock::acquire(&run).unwrap();
        drop(again);
        // a short-lived holder says what it is, for the refused run
        let reader = DirLock::acquire_for(&run, "", "a --report-only pass").unwrap();
        let msg = DirLock::acquire(&run).unwrap_err().to_string();
        assert!(msg.contains(", a --report-only pass"), "{msg}");
        drop(reader);
        // a file where the directory should be is an error, not a panic
        let file = dir.path().join("file");
        std::fs::write(&file, "x").unwrap();
        assert!(matches!(DirLock::acquire(&file), Err(ExpError::Io { .. })));
    }
}
