//! SROS2: DDS Security switched on as rcl switches it on, by `ROS_SECURITY_ENABLE`,
//! `ROS_SECURITY_STRATEGY`, `ROS_SECURITY_KEYSTORE` and the enclave (`--ros-args --enclave`,
//! overridden by `ROS_SECURITY_ENCLAVE_OVERRIDE`). ros2-client reads none of them. The enclave
//! folder holds the files `ros2 security create_enclave` writes, which RustDDS's built-in
//! plugins (PKI-DH authentication, permissions access control, AES-GCM-GMAC) read.

use std::path::{Path, PathBuf};

use log::warn;

/// The files an enclave must hold, by the names rmw_dds_common looks for.
pub const ENCLAVE_FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

/// rcl's default enclave when none is given.
const DEFAULT_ENCLAVE: &str = "/";

/// What happens when security is asked for and cannot be had.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Refuse to run.
    Enforce,
    /// Warn and run unsecured (rcl's default).
    Permissive,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SecurityError {
    #[error("SROS2: ROS_SECURITY_KEYSTORE is not set")]
    NoKeystore,
    #[error("SROS2: enclave `{enclave}` has no folder {}", .folder.display())]
    NoEnclave { enclave: String, folder: PathBuf },
    #[error("SROS2: {} is missing from the enclave", .0.display())]
    MissingFile(PathBuf),
    #[error("SROS2: enclave `{0}` must be an absolute name (start with /)")]
    EnclaveName(String),
}

/// The enclave folder to secure the participant with, or `None` to run unsecured: security
/// off, or asked for permissively and not available (logged). `enclave` is `--enclave`'s value.
pub fn enclave_folder(
    var: impl Fn(&str) -> Option<String>,
    enclave: Option<&str>,
) -> Result<Option<PathBuf>, SecurityError> {
    let set = |k: &str| var(k).filter(|v| !v.is_empty());
    // rcl compares exactly: "True" or "1" leave security off.
    if set("ROS_SECURITY_ENABLE").as_deref() != Some("true") {
        return Ok(None);
    }
    let strategy = match set("ROS_SECURITY_STRATEGY").as_deref() {
        Some("Enforce") => Strategy::Enforce,
        _ => Strategy::Permissive,
    };
    let name = set("ROS_SECURITY_ENCLAVE_OVERRIDE")
        .or_else(|| enclave.map(str::to_string))
        .unwrap_or_else(|| DEFAULT_ENCLAVE.to_string());
    if !name.starts_with('/') {
        return Err(SecurityError::EnclaveName(name));
    }
    match secure_root(set("ROS_SECURITY_KEYSTORE").as_deref(), &name) {
        Ok(folder) => Ok(Some(folder)),
        Err(e) if strategy == Strategy::Permissive => {
            warn!("{e}; running unsecured (ROS_SECURITY_STRATEGY is not Enforce)");
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// `KEYSTORE/enclaves/NAME`, when it holds every file of [`ENCLAVE_FILES`].
fn secure_root(keystore: Option<&str>, name: &str) -> Result<PathBuf, SecurityError> {
    let keystore = keystore.ok_or(SecurityError::NoKeystore)?;
    let folder = Path::new(keystore)
        .join("enclaves")
        .join(name.trim_start_matches('/'));
    if !folder.is_dir() {
        return Err(SecurityError::NoEnclave {
            enclave: name.to_string(),
            folder,
        });
    }
    match ENCLAVE_FILES
        .iter()
        .map(|f| folder.join(f))
        .find(|f| !f.is_file())
    {
        Some(missing) => Err(SecurityError::MissingFile(missing)),
        None => Ok(folder),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(
        pairs: &[(&str, &str)],
        enclave: Option<&str>,
    ) -> Result<Option<PathBuf>, SecurityError> {
        enclave_folder(
            |k| {
                pairs
                    .iter()
                    .find(|(name, _)| *name == k)
                    .map(|(_, v)| v.to_string())
            },
            enclave,
        )
    }

    fn keystore_with(enclave: &str, files: &[&str]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("enclaves").join(enclave);
        std::fs::create_dir_all(&folder).unwrap();
        for f in files {
            std::fs::write(folder.join(f), "x").unwrap();
        }
        dir
    }

    #[test]
    fn security_is_off_unless_enable_is_exactly_true() {
        for value in ["", "false", "True", "1"] {
            let vars = [
                ("ROS_SECURITY_ENABLE", value),
                ("ROS_SECURITY_STRATEGY", "Enforce"),
            ];
            assert_eq!(folder(&vars, None), Ok(None), "{value}");
        }
    }

    #[test]
    fn the_enclave_comes_from_the_override_then_the_argument() {
        let ks = keystore_with("odometry/node", &ENCLAVE_FILES);
        let root = ks.path().to_str().unwrap();
        let expected = ks.path().join("enclaves/odometry/node");
        let on = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", root),
        ];
        assert_eq!(
            folder(&on, Some("/odometry/node")),
            Ok(Some(expected.clone()))
        );
        let mut overridden = on.to_vec();
        overridden.push(("ROS_SECURITY_ENCLAVE_OVERRIDE", "/odometry/node"));
        assert_eq!(folder(&overridden, Some("/elsewhere")), Ok(Some(expected)));
        assert_eq!(
            folder(&on, Some("odometry/node")),
            Err(SecurityError::EnclaveName("odometry/node".into()))
        );
    }

    #[test]
    fn enforce_refuses_what_permissive_runs_unsecured() {
        let ks = keystore_with("node", &ENCLAVE_FILES[..4]);
        let root = ks.path().to_str().unwrap();
        let enforce = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", root),
        ];
        let err = folder(&enforce, Some("/node")).unwrap_err();
        assert_eq!(
            err,
            SecurityError::MissingFile(ks.path().join("enclaves/node/governance.p7s"))
        );
        assert!(err.to_string().contains("governance.p7s"), "{err}");
        assert!(matches!(
            folder(&enforce, Some("/other")),
            Err(SecurityError::NoEnclave { .. })
        ));
        assert_eq!(folder(&enforce[..2], None), Err(SecurityError::NoKeystore));
        let permissive = [
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Permissive"),
            ("ROS_SECURITY_KEYSTORE", root),
        ];
        assert_eq!(folder(&permissive, Some("/node")), Ok(None));
        assert_eq!(folder(&permissive[..2], None), Ok(None));
    }
}
