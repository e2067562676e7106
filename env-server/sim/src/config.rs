//! The configuration of a session: every table of the model, the physics tables and the
//! tasks' tables, loaded from one TOML document and validated.
//!
//! ```toml
//! [slave]
//! current_limit_a = 8.0
//! [bone]
//! site = "pedicle"
//! [breakthrough]
//! stop_latency_s = 0.2
//! ```
//!
//! This sits above [`crate::physics`] and [`crate::tasks`], whose parameter structs it
//! composes; nothing below imports it. The tables, their fields and defaults are documented
//! where they are used: [`crate::physics::params`] and each task's module.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use crate::physics::params::{
    BoneParams, DrillBitParams, FeedParams, FingerParams, HandParams, HapticParams, MasterParams, PhysicsParams, SensorParams, SlaveMotorParams, ThermalParams, TimingParams,
};
use crate::tasks::breakthrough::BreakthroughParams;
use crate::tasks::detector::DetectorParams;
use crate::tasks::feed_control::FeedControlParams;

/// Every parameter of the model, one table per subsystem. The unit of configuration for a
/// session: `toml::from_str::<ModelConfig>(doc)?.validate()?`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelConfig {
    pub timing: TimingParams,
    pub slave: SlaveMotorParams,
    pub master: MasterParams,
    pub haptic: HapticParams,
    pub bit: DrillBitParams,
    pub feed: FeedParams,
    pub hand: HandParams,
    pub finger: FingerParams,
    pub sensors: SensorParams,
    pub thermal: ThermalParams,
    pub bone: BoneParams,
    /// Rewards and episode end of the `FeedControl` task.
    pub feed_control: FeedControlParams,
    /// Stop, rewards and episode end of the `Breakthrough` task.
    pub breakthrough: BreakthroughParams,
    /// The built-in breakthrough detector of the `Breakthrough` task.
    pub detector: DetectorParams,
}

impl ModelConfig {
    /// Parses a TOML document (any subset of the tables) over the defaults and validates it.
    pub fn from_toml(doc: &str) -> Result<Self, ConfigError> {
        let cfg: ModelConfig = toml::from_str(doc).map_err(|e| ConfigError::Parse(e.message().to_string() + &span_hint(doc, e.span())))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every field against the range the model is valid for: the physics tables
    /// ([`PhysicsParams::validate`]), then `feed_control`, `breakthrough` and `detector`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.physics().validate()?;
        self.feed_control.validate()?;
        self.breakthrough.validate()?;
        self.detector.validate()
    }

    /// A copy of the eleven physics tables, what the rig, the bone and the tasks' drilling core
    /// are built from.
    ///
    /// `ModelConfig` is flat rather than holding a `PhysicsParams` because the TOML tables
    /// are flat (`[slave]`, not `[physics.slave]`), and serde's `flatten` cannot deny unknown
    /// fields (nor keep the error spans): a flat struct with `deny_unknown_fields`, copied out
    /// here, keeps the file layout, the error messages and the echoed configuration as they are.
    pub fn physics(&self) -> PhysicsParams {
        // Destructured in full so that a new table must be sorted here into physics or not.
        let ModelConfig { timing, slave, master, haptic, bit, feed, hand, finger, sensors, thermal, bone, feed_control: _, breakthrough: _, detector: _ } = *self;
        PhysicsParams { timing, slave, master, haptic, bit, feed, hand, finger, sensors, thermal, bone }
    }
}

/// " (at line N)" for a TOML error span, so the message points into the user's document.
fn span_hint(doc: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(s) => {
            let line = doc[..s.start.min(doc.len())].matches('\n').count() + 1;
            format!(" (at line {line}: `{}`)", doc[s].trim())
        }
        None => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::params::Site;

    #[test]
    fn defaults_validate() {
        ModelConfig::default().validate().unwrap();
    }

    #[test]
    fn partial_toml_overrides_one_field() {
        let cfg = ModelConfig::from_toml("[slave]\ncurrent_limit_a = 8.0\n[bone]\nsite = \"pedicle\"\n").unwrap();
        assert_eq!(cfg.slave.current_limit_a, 8.0);
        assert_eq!(cfg.bone.site, Site::Pedicle);
        assert_eq!(cfg.slave.torque_constant_nm_per_a, 0.135);
    }

    #[test]
    fn out_of_range_names_the_field() {
        let err = ModelConfig::from_toml("[slave]\ncurrent_limit_a = -1.0\n").unwrap_err();
        assert!(matches!(&err, ConfigError::OutOfRange { field, .. } if field == "slave.current_limit_a"), "{err}");
        let err = ModelConfig::from_toml("[hand]\nforce_n = [90.0, 60.0]\n").unwrap_err();
        assert!(err.to_string().contains("hand.force_n"), "{err}");
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let err = ModelConfig::from_toml("[slave]\ncurrent_limit = 8.0\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("current_limit"), "{msg}");
        assert!(matches!(err, ConfigError::Parse(_)));
    }

    #[test]
    fn nan_is_out_of_range() {
        let mut cfg = ModelConfig::default();
        cfg.thermal.heat_fraction = f64::NAN;
        assert!(cfg.validate().unwrap_err().to_string().contains("thermal.heat_fraction"));
    }

    #[test]
    fn timing_must_nest() {
        let err = ModelConfig::from_toml("[timing]\nhaptic_period_s = 0.00105\n").unwrap_err();
        assert!(err.to_string().contains("timing.haptic_period_s"), "{err}");
    }
}
