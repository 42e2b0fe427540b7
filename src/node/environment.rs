//! The DDS participant the ROS 2 environment asks for: `ROS_DOMAIN_ID`,
//! `ROS_AUTOMATIC_DISCOVERY_RANGE` and SROS2's variables ([`security`](super::security)), with
//! rmw's names and meanings. ros2-client reads none of them (its `Context::new()` always joins
//! domain 0 on every interface, unsecured), so the node does.

use std::net::Ipv4Addr;
use std::path::PathBuf;

use ros2_client::dds::rustdds::{
    DomainParticipant, DomainParticipantBuilder, DomainParticipantSecurityConfigFiles,
};

use super::security::{self, SecurityError};

/// Where discovery may reach.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiscoveryRange {
    /// Loopback only: nothing leaves this machine.
    Localhost,
    /// Every interface (rmw's default).
    Subnet,
    /// rmw: no discovery beyond this process. RustDDS cannot switch discovery off, so this is
    /// run as `Localhost` (still nothing leaves the machine) and logged.
    Off,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Environment {
    pub domain_id: u16,
    pub range: DiscoveryRange,
    /// The SROS2 enclave folder; `None` runs unsecured.
    pub security: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvironmentError {
    /// DDS port numbers overflow above domain 232 (RTPS port mapping).
    #[error("ROS_DOMAIN_ID=`{0}`: must be an integer from 0 to 232")]
    DomainId(String),
    #[error("ROS_AUTOMATIC_DISCOVERY_RANGE=`{0}`: use LOCALHOST, SUBNET, OFF or SYSTEM_DEFAULT")]
    Range(String),
    #[error(transparent)]
    Security(#[from] SecurityError),
}

impl Environment {
    /// `enclave` is `--ros-args --enclave`'s value.
    pub fn from_env(enclave: Option<&str>) -> Result<Self, EnvironmentError> {
        Environment::from_vars(|k| std::env::var(k).ok(), enclave)
    }

    /// Unset or empty variables take rmw's defaults (domain 0, SUBNET, unsecured); the
    /// deprecated `ROS_LOCALHOST_ONLY=1` still means LOCALHOST when no range is given.
    pub fn from_vars(
        var: impl Fn(&str) -> Option<String>,
        enclave: Option<&str>,
    ) -> Result<Self, EnvironmentError> {
        let set = |k: &str| {
            var(k)
                .map(|v| v.trim().to_string())
                .filter(|v| !v.is_empty())
        };
        let domain_id = match set("ROS_DOMAIN_ID") {
            None => 0,
            Some(v) => v
                .parse::<u16>()
                .ok()
                .filter(|d| *d <= 232)
                .ok_or(EnvironmentError::DomainId(v))?,
        };
        let range = match set("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref() {
            None | Some("SYSTEM_DEFAULT") => {
                if set("ROS_LOCALHOST_ONLY").as_deref() == Some("1") {
                    DiscoveryRange::Localhost
                } else {
                    DiscoveryRange::Subnet
                }
            }
            Some("LOCALHOST") => DiscoveryRange::Localhost,
            Some("SUBNET") => DiscoveryRange::Subnet,
            Some("OFF") => DiscoveryRange::Off,
            Some(other) => return Err(EnvironmentError::Range(other.to_string())),
        };
        let security = security::enclave_folder(&var, enclave)?;
        Ok(Environment {
            domain_id,
            range,
            security,
        })
    }

    pub fn participant(&self) -> ros2_client::CreateResult<DomainParticipant> {
        let builder = DomainParticipantBuilder::new(self.domain_id);
        let builder = match self.range {
            DiscoveryRange::Subnet => builder,
            DiscoveryRange::Localhost | DiscoveryRange::Off => {
                builder.with_only_networks([Ipv4Addr::LOCALHOST])
            }
        };
        let builder = match &self.security {
            None => builder,
            // The keys `ros2 security` writes are not password-protected.
            Some(folder) => builder.builtin_security(
                DomainParticipantSecurityConfigFiles::with_ros_default_names(folder, String::new()),
            ),
        };
        Ok(builder.build()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> Result<Environment, EnvironmentError> {
        Environment::from_vars(
            |k| {
                pairs
                    .iter()
                    .find(|(name, _)| *name == k)
                    .map(|(_, v)| v.to_string())
            },
            None,
        )
    }

    #[test]
    fn ros_environment_variables_pick_domain_and_range() {
        assert_eq!(
            env(&[]).unwrap(),
            Environment {
                domain_id: 0,
                range: DiscoveryRange::Subnet,
                security: None,
            }
        );
        let e = env(&[
            ("ROS_DOMAIN_ID", "42"),
            ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"),
        ])
        .unwrap();
        assert_eq!((e.domain_id, e.range), (42, DiscoveryRange::Localhost));
        assert_eq!(
            env(&[("ROS_LOCALHOST_ONLY", "1")]).unwrap().range,
            DiscoveryRange::Localhost
        );
        assert_eq!(
            env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")])
                .unwrap()
                .range,
            DiscoveryRange::Off
        );
        assert_eq!(
            env(&[("ROS_DOMAIN_ID", "233")]).unwrap_err(),
            EnvironmentError::DomainId("233".into())
        );
        assert_eq!(
            env(&[("ROS_DOMAIN_ID", "one")]).unwrap_err(),
            EnvironmentError::DomainId("one".into())
        );
        assert_eq!(
            env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "localhost")]).unwrap_err(),
            EnvironmentError::Range("localhost".into())
        );
    }
}
