//! The run directory of a commissioning run, written as the run goes so a
//! crash keeps what was measured:
//!
//! | file | written | what |
//! |---|---|---|
//! | `run.json` | at the start, again at the end | procedure name, its SHA-256, the bench file's, seed, start time, device identities, outcome, wall time |
//! | `procedure.toml`, `bench.toml` | at the start | the inputs, as run |
//! | `calibration.json` | after the calibrations | versioned calibration results (`version`) |
//! | `loop.json` | after the loop measurement | transfer functions and margins |
//! | `acceptance.json` | after acceptance | spectra and RMS per DOF |
//! | `verdicts.json`, `junit.xml` | after every step | every verdict so far |
//! | `raw/*.mcap` | during the acceptance records | raw boards' samples (the DAQ's recorder) |
//! | `report.html`, `report.md`, `figures/` | at the end (`bpc report RUN` again) | the report |

use std::io::Write as _;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

/// A run directory could not be written.
#[derive(Debug, thiserror::Error)]
#[error("run directory {path}: {source}")]
pub struct RunDirError {
    /// The file.
    pub path: PathBuf,
    /// The error.
    pub source: std::io::Error,
}

/// The SHA-256 of a text, lower-case hex.
pub fn sha256_hex(text: &str) -> String {
    let d = Sha256::digest(text.as_bytes());
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Files of one run.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// Create `dir` (and its parents); it must not hold a run already.
    pub fn create(dir: &Path) -> Result<RunDir, RunDirError> {
        let err = |source| RunDirError {
            path: dir.to_path_buf(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(err)?;
        if dir.join("run.json").exists() {
            return Err(err(std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "it already holds a run (run.json); choose another --out",
            )));
        }
        Ok(RunDir {
            root: dir.to_path_buf(),
        })
    }

    /// Open an existing run (for `bpc report` and `bpc accept --from`).
    pub fn open(dir: &Path) -> Result<RunDir, RunDirError> {
        if !dir.join("run.json").exists() {
            return Err(RunDirError {
                path: dir.to_path_buf(),
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "no run.json: not a run directory of `bpc commission`",
                ),
            });
        }
        Ok(RunDir {
            root: dir.to_path_buf(),
        })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// A path inside the run.
    pub fn join(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// Write a file whole (through a temporary, so a crash never leaves half a file).
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<(), RunDirError> {
        let path = self.join(name);
        let err = |source| RunDirError {
            path: path.clone(),
            source,
        };
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(err)?;
        }
        let tmp = path.with_extension("partial");
        let mut f = std::fs::File::create(&tmp).map_err(err)?;
        f.write_all(bytes).map_err(err)?;
        f.sync_all().map_err(err)?;
        std::fs::rename(&tmp, &path).map_err(err)
    }

    /// Write a value as pretty JSON.
    pub fn write_json<T: serde::Serialize>(
        &self,
        name: &str,
        value: &T,
    ) -> Result<(), RunDirError> {
        let text = serde_json::to_vec_pretty(value).map_err(|e| RunDirError {
            path: self.join(name),
            source: std::io::Error::other(e),
        })?;
        self.write(name, &text)
    }

    /// Read a JSON file of the run.
    pub fn read_json<T: serde::de::DeserializeOwned>(&self, name: &str) -> Result<T, RunDirError> {
        let path = self.join(name);
        let text = std::fs::read(&path).map_err(|source| RunDirError {
            path: path.clone(),
            source,
        })?;
        serde_json::from_slice(&text).map_err(|e| RunDirError {
            path,
            source: std::io::Error::new(std::io::ErrorKind::InvalidData, e),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_a_known_text() {
        // FIPS 180-2 example: SHA-256("abc").
        assert_eq!(
            sha256_hex("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn files_are_written_whole_and_a_run_is_not_overwritten() {
        let dir = std::env::temp_dir().join(format!("bpc-run-dir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let run = RunDir::create(&dir).unwrap();
        run.write_json("run.json", &serde_json::json!({"a": 1}))
            .unwrap();
        assert!(!dir.join("run.partial").exists());
        let back: serde_json::Value = run.read_json("run.json").unwrap();
        assert_eq!(back["a"], 1);
        let e = RunDir::create(&dir).unwrap_err();
        assert!(e.to_string().contains("already holds a run"), "{e}");
        assert!(RunDir::open(&dir).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
