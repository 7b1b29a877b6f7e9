//! Credential files of a `--secure` run: one `user:password` line in a file only its owner may read.
//!
//! The secret only ever travels as a file path (never argv, never another process's environment), so the
//! file's mode is the whole protection: a credential file readable by group or others is refused, not used.

use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Why a credential file could not be written or used.
#[derive(Debug, thiserror::Error)]
pub enum CredentialError {
    /// The file does not exist or cannot be read.
    #[error("credential file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// Group or others may read or write the file: the secret may have leaked, so it is not used.
    #[error("credential file {path} has mode {mode:o}; it must be readable by its owner only (chmod 600 {path})")]
    WrongMode {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The file is not one `user:password` line.
    #[error("credential file {path} is not one USER:PASSWORD line ({why})")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        why: &'static str,
    },
    /// The system's random source failed, so no password could be made.
    #[error("no random password: {0}")]
    Random(String),
}

/// A user name and its password, as the router's user dictionary knows them.
#[derive(Clone, PartialEq, Eq)]
pub struct Credential {
    /// The zenoh user name (the ACL's subject).
    pub user: String,
    /// The secret.
    pub password: String,
}

impl std::fmt::Debug for Credential {
    // The password never reaches a log line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credential").field("user", &self.user).field("password", &"<redacted>").finish()
    }
}

impl Credential {
    /// A credential for `user` with a fresh random password (192 bits, hex).
    pub fn generate(user: &str) -> Result<Self, CredentialError> {
        let mut bytes = [0u8; 24];
        getrandom::fill(&mut bytes).map_err(|e| CredentialError::Random(e.to_string()))?;
        let password = bytes.iter().map(|b| format!("{b:02x}")).collect();
        Ok(Self { user: user.to_owned(), password })
    }

    /// The `user:password` line of this credential.
    pub fn line(&self) -> String {
        format!("{}:{}", self.user, self.password)
    }

    /// Reads a credential file, refusing one that group or others can access.
    pub fn read(path: &Path) -> Result<Self, CredentialError> {
        let io = |source| CredentialError::Io { path: path.to_owned(), source };
        let mode = std::fs::metadata(path).map_err(io)?.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(CredentialError::WrongMode { path: path.to_owned(), mode });
        }
        let text = std::fs::read_to_string(path).map_err(io)?;
        let format = |why| CredentialError::Format { path: path.to_owned(), why };
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let line = lines.next().ok_or_else(|| format("it is empty"))?;
        if lines.next().is_some() {
            return Err(format("it has more than one line"));
        }
        let (user, password) = line.trim().split_once(':').ok_or_else(|| format("there is no ':'"))?;
        if user.is_empty() || password.is_empty() {
            return Err(format("the user or the password is empty"));
        }
        Ok(Self { user: user.to_owned(), password: password.to_owned() })
    }
}

/// Writes `contents` to `path` with mode 0600 (created so, never widened in between), replacing the file.
pub fn write_secret(path: &Path, contents: &str) -> Result<(), CredentialError> {
    let io = |source| CredentialError::Io { path: path.to_owned(), source };
    let tmp = path.with_extension("tmp");
    let _ = std::fs::remove_file(&tmp);
    let mut file = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(&tmp).map_err(io)?;
    file.write_all(contents.as_bytes()).and_then(|()| file.sync_all()).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_credential_reads_back_and_a_widened_one_is_refused() {
        let dir = std::env::temp_dir().join(format!("d2a-cred-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bob.cred");
        let cred = Credential::generate("agent.Bob").unwrap();
        write_secret(&path, &cred.line()).unwrap();
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(Credential::read(&path).unwrap(), cred);
        assert!(!format!("{cred:?}").contains(&cred.password), "Debug hides the password");

        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = Credential::read(&path).unwrap_err();
        assert!(matches!(err, CredentialError::WrongMode { mode: 0o644, .. }), "{err}");

        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        std::fs::write(&path, "no separator").unwrap();
        assert!(matches!(Credential::read(&path), Err(CredentialError::Format { .. })));
        assert!(matches!(Credential::read(&dir.join("missing.cred")), Err(CredentialError::Io { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn generated_passwords_differ() {
        assert_ne!(Credential::generate("x").unwrap().password, Credential::generate("x").unwrap().password);
    }
}
