//! The credentials of one `--secure` run, kept in `<run dir>/secrets/` (mode 0700).
//!
//! Each grant (the GM, each participant, a newcomer the operator admits, the taps, other routers) has its
//! own `<user>.cred` file (0600) with a random password made for this run; `users` is the router's
//! dictionary of all of them and `roster.json` says which grant each belongs to, so a router opened later
//! (`d2a router --secure --run-dir`) derives the same access-control list.

use bus_schema::acl::{access_control, Grant};
use bus_schema::credentials::{write_secret, Credential, CredentialError};
use bus_schema::{ParticipantName, RouterSecurity, RouterTls, RunId, RunKeys};
use serde::{Deserialize, Serialize};
use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Why a run's credentials could not be issued or used.
#[derive(Debug, thiserror::Error)]
pub enum SecretsError {
    /// A file or directory of the secrets could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The run has no credentials (it was not started `--secure`, or this is the wrong directory).
    #[error("{dir} holds no credentials of a --secure run (start it with d2a run --secure, or pass --run-dir of one)")]
    NotSecure {
        /// The secrets directory looked at.
        dir: PathBuf,
    },
    /// The roster names a different run.
    #[error("{path} holds the credentials of run {found}, not of run {expected}")]
    OtherRun {
        /// The roster file.
        path: PathBuf,
        /// The run it names.
        found: String,
        /// The run asked for.
        expected: String,
    },
    /// The run is secure but neither a credential file nor a run directory holding one was named.
    #[error("a --secure run needs a credential: pass --credentials FILE, or --run-dir DIR of the run")]
    NoCredential,
    /// No credential was issued to this participant.
    #[error("no credential was issued to {name} in {dir}; the operator issues one with: d2a credentials add {name} --run-dir RUN_DIR")]
    UnknownParticipant {
        /// The participant.
        name: String,
        /// The secrets directory.
        dir: PathBuf,
    },
    /// The roster file is not valid.
    #[error("{path}: {message}")]
    Roster {
        /// The roster file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A credential file is missing, malformed or readable by others.
    #[error(transparent)]
    Credential(#[from] CredentialError),
}

/// One grant as `roster.json` keeps it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "grant", rename_all = "snake_case")]
enum Entry {
    Gm,
    Participant { name: ParticipantName },
    Newcomer { name: ParticipantName },
    Tap,
    Router,
}

impl From<&Grant> for Entry {
    fn from(g: &Grant) -> Self {
        match g {
            Grant::Gm => Entry::Gm,
            Grant::Participant(name) => Entry::Participant { name: name.clone() },
            Grant::Newcomer(name) => Entry::Newcomer { name: name.clone() },
            Grant::Tap => Entry::Tap,
            Grant::Router => Entry::Router,
        }
    }
}

impl From<&Entry> for Grant {
    fn from(e: &Entry) -> Self {
        match e {
            Entry::Gm => Grant::Gm,
            Entry::Participant { name } => Grant::Participant(name.clone()),
            Entry::Newcomer { name } => Grant::Newcomer(name.clone()),
            Entry::Tap => Grant::Tap,
            Entry::Router => Grant::Router,
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct Roster {
    run: RunId,
    grants: Vec<Entry>,
}

/// The credentials of one run.
#[derive(Debug, Clone)]
pub struct RunSecrets {
    dir: PathBuf,
    run: RunId,
    grants: Vec<Grant>,
}

/// The secrets directory of the run in `run_dir`.
pub fn secrets_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("secrets")
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> SecretsError + '_ {
    move |source| SecretsError::Io { path: path.to_owned(), source }
}

impl RunSecrets {
    /// Makes sure run `run` in `run_dir` has a credential for each of `grants` (plus the GM, a tap and
    /// other routers), making the missing ones with fresh random passwords; credentials issued before (by an
    /// earlier start of the run, or by the operator for a newcomer) are kept.
    pub fn issue(run_dir: &Path, run: &RunId, grants: &[Grant]) -> Result<Self, SecretsError> {
        let dir = secrets_dir(run_dir);
        std::fs::DirBuilder::new().recursive(true).mode(0o700).create(&dir).map_err(io(&dir))?;
        // A directory made before (or by hand) is narrowed too: only the operator lists its credentials.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).map_err(io(&dir))?;
        let mut secrets = match Self::load(run_dir, run) {
            Ok(s) => s,
            Err(SecretsError::NotSecure { .. }) => Self { dir, run: run.clone(), grants: Vec::new() },
            Err(e) => return Err(e),
        };
        for grant in [Grant::Gm, Grant::Tap, Grant::Router].iter().chain(grants) {
            secrets.add(grant)?;
        }
        secrets.save()?;
        Ok(secrets)
    }

    /// The credentials of run `run` in `run_dir`, as issued before.
    pub fn load(run_dir: &Path, run: &RunId) -> Result<Self, SecretsError> {
        let dir = secrets_dir(run_dir);
        let path = dir.join("roster.json");
        if !path.exists() {
            return Err(SecretsError::NotSecure { dir });
        }
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let roster: Roster = serde_json::from_str(&text)
            .map_err(|e| SecretsError::Roster { path: path.clone(), message: e.to_string() })?;
        if &roster.run != run {
            return Err(SecretsError::OtherRun { path, found: roster.run.to_string(), expected: run.to_string() });
        }
        Ok(Self { dir, run: roster.run, grants: roster.grants.iter().map(Grant::from).collect() })
    }

    /// Issues a credential to a newcomer (`d2a credentials add`), returning its file. A name already issued
    /// keeps its credential.
    pub fn add_newcomer(&mut self, name: &ParticipantName) -> Result<PathBuf, SecretsError> {
        let known = self.grants.iter().any(|g| matches!(g, Grant::Participant(n) | Grant::Newcomer(n) if n == name));
        if !known {
            self.add(&Grant::Newcomer(name.clone()))?;
            self.save()?;
        }
        self.participant(name)
    }

    fn add(&mut self, grant: &Grant) -> Result<(), SecretsError> {
        let path = self.path_of(grant);
        if !self.grants.contains(grant) || !path.exists() {
            write_secret(&path, &Credential::generate(&grant.user())?.line())?;
        }
        if !self.grants.contains(grant) {
            self.grants.push(grant.clone());
        }
        Ok(())
    }

    /// Rewrites the roster and the router's user dictionary from the credential files.
    fn save(&self) -> Result<(), SecretsError> {
        let mut users = String::new();
        for grant in &self.grants {
            users.push_str(&Credential::read(&self.path_of(grant))?.line());
            users.push('\n');
        }
        write_secret(&self.dir.join("users"), &users)?;
        let roster = Roster { run: self.run.clone(), grants: self.grants.iter().map(Entry::from).collect() };
        let path = self.dir.join("roster.json");
        let text = serde_json::to_string_pretty(&roster).expect("a roster serialises");
        write_secret(&path, &text).map_err(SecretsError::from)
    }

    fn path_of(&self, grant: &Grant) -> PathBuf {
        self.dir.join(format!("{}.cred", grant.user()))
    }

    /// The credential file of the GM.
    pub fn gm(&self) -> PathBuf {
        self.path_of(&Grant::Gm)
    }

    /// The read-only credential file of taps.
    pub fn tap(&self) -> PathBuf {
        self.path_of(&Grant::Tap)
    }

    /// The credential file routers present to each other.
    pub fn router(&self) -> PathBuf {
        self.path_of(&Grant::Router)
    }

    /// The credential file of participant `name`: an error naming it if none was issued.
    pub fn participant(&self, name: &ParticipantName) -> Result<PathBuf, SecretsError> {
        let grant =
            self.grants
                .iter()
                .find(|g| matches!(g, Grant::Participant(n) | Grant::Newcomer(n) if n == name))
                .ok_or_else(|| SecretsError::UnknownParticipant { name: name.to_string(), dir: self.dir.clone() })?;
        Ok(self.path_of(grant))
    }

    /// What a router of this run enforces: the user dictionary and the access-control list of the grants.
    pub fn router_security(&self, tls: Option<RouterTls>) -> RouterSecurity {
        RouterSecurity {
            users: self.dir.join("users"),
            access_control: access_control(&RunKeys::new(self.run.clone()), &self.grants),
            credentials: Some(self.router()),
            tls,
        }
    }
}

/// Whose credential an operator-run process (`d2a tap`, `d2a join`, `d2a play`) uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Holder {
    /// A read-only tap.
    Tap,
    /// A participant (played by a person, or a newcomer).
    Participant(ParticipantName),
}

/// The `--secure` options of `d2a tap`, `d2a join` and `d2a play`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SecureArgs {
    /// `--secure`: the run's router demands a credential.
    pub secure: bool,
    /// `--credentials FILE`: the credential to use (e.g. copied to another host), instead of the run
    /// directory's.
    pub credentials: Option<PathBuf>,
}

/// How an operator-run process authenticates: secure when asked (`--secure`, `--credentials`) or when the run
/// directory's meta.json says the run is; the credential is `--credentials`, else the one the run directory
/// holds for `holder`. The file is checked here, so a missing one or one others can read is said at once.
pub fn client_security(
    args: &SecureArgs,
    run_dir: Option<&Path>,
    target: &crate::locate::Target,
    holder: &Holder,
) -> Result<bus_schema::ClientSecurity, SecretsError> {
    let secure = args.secure || args.credentials.is_some() || target.meta.as_ref().is_some_and(|m| m.secure);
    if !secure {
        return Ok(bus_schema::ClientSecurity { credentials: None });
    }
    let path = match (&args.credentials, run_dir, &target.run) {
        (Some(path), _, _) => path.clone(),
        (None, Some(dir), Some(run)) => {
            let secrets = RunSecrets::load(dir, run)?;
            match holder {
                Holder::Tap => secrets.tap(),
                Holder::Participant(name) => secrets.participant(name)?,
            }
        }
        _ => return Err(SecretsError::NoCredential),
    };
    Credential::read(&path)?;
    Ok(bus_schema::ClientSecurity { credentials: Some(path) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issued_credentials_are_private_kept_and_named() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunId::new("r1").unwrap();
        let alice = ParticipantName::new("Alice").unwrap();
        let secrets = RunSecrets::issue(dir.path(), &run, &[Grant::Participant(alice.clone())]).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&secrets_dir(dir.path())), 0o700);
        let file = secrets.participant(&alice).unwrap();
        assert_eq!(mode(&file), 0o600);
        assert_eq!(mode(&secrets_dir(dir.path()).join("users")), 0o600);
        let first = std::fs::read(&file).unwrap();

        // A second start keeps what was issued; a newcomer gets its own credential.
        let mut again = RunSecrets::issue(dir.path(), &run, &[Grant::Participant(alice.clone())]).unwrap();
        assert_eq!(std::fs::read(&file).unwrap(), first);
        let dora = ParticipantName::new("Dora").unwrap();
        let err = again.participant(&dora).unwrap_err();
        assert!(err.to_string().contains("d2a credentials add Dora"), "{err}");
        let dora_file = again.add_newcomer(&dora).unwrap();
        assert_eq!(Credential::read(&dora_file).unwrap().user, "agent.Dora");
        let users = std::fs::read_to_string(secrets_dir(dir.path()).join("users")).unwrap();
        assert_eq!(users.lines().count(), 5, "gm, tap, router, Alice, Dora");
        assert!(RunSecrets::load(dir.path(), &RunId::new("r2").unwrap()).is_err(), "another run's id is refused");
    }
}
