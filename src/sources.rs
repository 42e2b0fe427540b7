//! Every velocity source, built by name from its config: the one place that knows them all, so
//! the pipeline and its [`VelocitySource`] trait know none of them.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::nets::source::{Inference, NetworkSource};
use crate::nets::weights::WeightsError;
use crate::pdr::{Pdr, PdrConfig};
use crate::velocity::{Method, MethodSpec, VelocitySource, Zero};

/// Builds `spec`'s method; a network loads the weights [`WeightsPaths::of`] finds for it.
pub fn build(
    spec: &MethodSpec,
    pdr: &PdrConfig,
    rate_hz: f64,
    weights: &WeightsPaths,
    inference: Inference,
) -> Result<Box<dyn VelocitySource>, WeightsError> {
    if let Some(path) = weights.of(spec) {
        return Ok(Box::new(NetworkSource::load(
            &path,
            spec.method.name(),
            inference,
        )?));
    }
    Ok(match spec.method {
        Method::Pdr => Box::new(Pdr::new(pdr.clone(), rate_hz)),
        _ => Box::new(Zero),
    })
}

/// Where the networks' weights are (`weights:` in the parameters).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WeightsPaths {
    pub ronin_resnet: PathBuf,
    pub res2net_cbam: PathBuf,
    pub ronin_lstm: PathBuf,
    pub ronin_tcn: PathBuf,
    pub ionet: PathBuf,
}

impl Default for WeightsPaths {
    fn default() -> Self {
        WeightsPaths {
            ronin_resnet: "models/ronin-resnet.bpk".into(),
            res2net_cbam: "models/res2net-cbam.bpk".into(),
            ronin_lstm: "models/ronin-lstm.bpk".into(),
            ronin_tcn: "models/ronin-tcn.bpk".into(),
            ionet: "models/ionet.bpk".into(),
        }
    }
}

/// Names the folder that holds `models/` when the binary runs away from both its source tree
/// and an install prefix.
pub const HOME_VARIABLE: &str = "INERTIAL_ODOMETRY_HOME";

impl WeightsPaths {
    /// The weights `spec` runs on, resolved: the file it names, or else this table's for its
    /// network. None for a method without weights.
    pub fn of(&self, spec: &MethodSpec) -> Option<PathBuf> {
        let shipped = match spec.method {
            Method::Zero | Method::Pdr => return None,
            Method::RoninResnet => &self.ronin_resnet,
            Method::Res2netCbam => &self.res2net_cbam,
            Method::RoninLstm => &self.ronin_lstm,
            Method::RoninTcn => &self.ronin_tcn,
            Method::Ionet => &self.ionet,
        };
        Some(self.resolve(spec.weights.as_deref().unwrap_or(shipped)))
    }

    /// A relative path is looked for under each of [`WeightsPaths::roots`] in turn; the first
    /// that holds it wins. Unfound, it stays relative, and loading it names it as given.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        find(p, &Self::roots())
    }

    /// The working directory, `$INERTIAL_ODOMETRY_HOME`, the install prefix's
    /// `share/inertial_odometry` (the binary in `PREFIX/bin`, as `cargo install` puts it, or in
    /// `PREFIX/lib/inertial_odometry`, as colcon does), and the source tree it was built from
    /// (where the shipped weights live in a checkout).
    pub fn roots() -> Vec<PathBuf> {
        let mut roots = vec![PathBuf::new()];
        if let Some(home) = std::env::var_os(HOME_VARIABLE) {
            roots.push(home.into());
        }
        if let Some(dir) = std::env::current_exe()
            .ok()
            .and_then(|exe| exe.parent().map(Path::to_path_buf))
        {
            roots.extend(
                dir.ancestors()
                    .skip(1)
                    .take(2)
                    .map(|prefix| prefix.join("share/inertial_odometry")),
            );
        }
        roots.push(env!("CARGO_MANIFEST_DIR").into());
        roots
    }
}

fn find(p: &Path, roots: &[PathBuf]) -> PathBuf {
    if p.is_absolute() {
        return p.to_path_buf();
    }
    roots
        .iter()
        .map(|root| root.join(p))
        .find(|c| c.exists())
        .unwrap_or_else(|| p.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_weights_resolve_under_the_first_root_that_holds_them() {
        let (empty, prefix) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let share = prefix.path().join("share/inertial_odometry");
        std::fs::create_dir_all(share.join("models")).unwrap();
        std::fs::write(share.join("models/a.bpk"), b"").unwrap();
        let roots = [empty.path().to_path_buf(), share.clone()];
        let p = Path::new("models/a.bpk");
        assert_eq!(find(p, &roots), share.join(p));
        assert_eq!(
            find(Path::new("models/b.bpk"), &roots),
            Path::new("models/b.bpk")
        );
        let shipped = WeightsPaths::default();
        assert!(shipped.resolve(&shipped.ronin_resnet).is_file());
    }
}
