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

use crate::error::{cut, ConfigError};
use crate::physics::params::{
    BoneParams, CuttingParams, DrillBitParams, FeedParams, FingerParams, HandParams, HapticParams,
    MasterParams, PhysicsParams, SensorParams, SlaveMotorParams, ThermalParams, TimingParams,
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
    pub cutting: CuttingParams,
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
        let cfg: ModelConfig =
            toml::from_str(doc).map_err(|e| parse_error(doc, e.message(), e.span()))?;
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

    /// A copy of the twelve physics tables, what the rig, the bone and the tasks' drilling core
    /// are built from.
    ///
    /// `ModelConfig` is flat rather than holding a `PhysicsParams` because the TOML tables
    /// are flat (`[slave]`, not `[physics.slave]`), and serde's `flatten` cannot deny unknown
    /// fields (nor keep the error spans): a flat struct with `deny_unknown_fields`, copied out
    /// here, keeps the file layout, the error messages and the echoed configuration as they are.
    pub fn physics(&self) -> PhysicsParams {
        // Destructured in full so that a new table must be sorted here into physics or not.
        let ModelConfig {
            timing,
            slave,
            master,
            haptic,
            bit,
            cutting,
            feed,
            hand,
            finger,
            sensors,
            thermal,
            bone,
            feed_control: _,
            breakthrough: _,
            detector: _,
        } = *self;
        PhysicsParams {
            timing,
            slave,
            master,
            haptic,
            bit,
            cutting,
            feed,
            hand,
            finger,
            sensors,
            thermal,
            bone,
        }
    }
}

/// Longest excerpt of the user's document quoted in an error, bytes: the document may be
/// megabytes, and the message goes back over the wire.
const MAX_QUOTE_BYTES: usize = 120;

/// Longest key of the user's document named in an error, bytes: enough to recognise a typo,
/// and short enough that the list of valid names after it fits in the server's status.
const MAX_KEY_BYTES: usize = 64;

/// The dotted key at byte `at` of `doc`: the last `[table]` header before it and the key of
/// its line (`slave.current_limit_a`), if the line has one. Each part is cut to
/// [`MAX_KEY_BYTES`].
fn key_at(doc: &str, at: usize) -> Option<String> {
    let at = at.min(doc.len());
    let line_start = doc[..at].rfind('\n').map_or(0, |i| i + 1);
    let line = doc[line_start..].lines().next().unwrap_or("");
    let key = line
        .split_once('=')
        .map(|(k, _)| cut(k.trim().trim_matches('"'), MAX_KEY_BYTES))
        .filter(|k| !k.is_empty() && !k.starts_with('['))?;
    let table = doc[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('[') && l.ends_with(']'))
        .map(|l| {
            cut(
                l.trim_matches(|c| c == '[' || c == ']').trim(),
                MAX_KEY_BYTES,
            )
        });
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key,
    })
}

/// serde's "unknown field `sitee`, expected one of `site`, `randomize`, …" as "unknown field
/// 'sitee'; the fields of [bone] are: site, randomize, …", `field` being the dotted key
/// (`bone.sitee`; a key outside any table is a table name). The names are the model's own
/// (bounded by its tables, whole, so that a user sees every one); only the user's key is cut.
fn unknown_field(message: &str, field: &str) -> Option<String> {
    let rest = message.strip_prefix("unknown field `")?;
    // The last ", expected": the user's key may hold one, the model's names do not.
    let (name, expected) = rest.rsplit_once("`, expected ").or_else(|| {
        rest.rsplit_once("`, there are no fields")
            .map(|(n, _)| (n, ""))
    })?;
    let names: Vec<&str> = expected.split('`').skip(1).step_by(2).collect();
    let name = cut(name, MAX_KEY_BYTES);
    let valid = if names.is_empty() {
        "none".to_string()
    } else {
        names.join(", ")
    };
    Some(match field.rsplit_once('.') {
        Some((table, _)) => format!("unknown field '{name}'; the fields of [{table}] are: {valid}"),
        None => format!("unknown table '{name}'; the tables are: {valid}"),
    })
}

/// A TOML error as a [`ConfigError::Parse`] naming the dotted key and quoting its line.
fn parse_error(doc: &str, message: &str, span: Option<std::ops::Range<usize>>) -> ConfigError {
    let message = if message.trim().is_empty() {
        "not a valid value"
    } else {
        message.trim()
    };
    match span {
        Some(s) => {
            let start = s.start.min(doc.len());
            let line_no = doc[..start].matches('\n').count() + 1;
            let line_start = doc[..start].rfind('\n').map_or(0, |i| i + 1);
            let line = doc[line_start..].lines().next().unwrap_or("").trim();
            let field = key_at(doc, start).unwrap_or_else(|| "config_toml".to_string());
            // A table header's name is its key (`[bonee]`, refused by the top level).
            let header = line
                .strip_prefix('[')
                .and_then(|l| l.strip_suffix(']'))
                .map(|t| cut(t.trim(), MAX_KEY_BYTES));
            let message = unknown_field(message, header.as_deref().unwrap_or(&field))
                .unwrap_or_else(|| cut(message, 300));
            ConfigError::Parse {
                field,
                message: format!(
                    "{message} (at line {line_no}: `{}`)",
                    cut(line, MAX_QUOTE_BYTES)
                ),
            }
        }
        None => ConfigError::Parse {
            field: "config_toml".to_string(),
            message: cut(message, 300),
        },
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
        let cfg =
            ModelConfig::from_toml("[slave]\ncurrent_limit_a = 8.0\n[bone]\nsite = \"pedicle\"\n")
                .unwrap();
        assert_eq!(cfg.slave.current_limit_a, 8.0);
        assert_eq!(cfg.bone.site, Site::Pedicle);
        assert_eq!(cfg.slave.torque_constant_nm_per_a, 0.135);
    }

    #[test]
    fn out_of_range_names_the_field() {
        let err = ModelConfig::from_toml("[slave]\ncurrent_limit_a = -1.0\n").unwrap_err();
        assert!(
            matches!(&err, ConfigError::OutOfRange { field, .. } if field == "slave.current_limit_a"),
            "{err}"
        );
        let err = ModelConfig::from_toml("[hand]\nforce_n = [90.0, 60.0]\n").unwrap_err();
        assert!(err.to_string().contains("hand.force_n"), "{err}");
    }

    #[test]
    fn unknown_key_is_refused_with_its_name() {
        let err = ModelConfig::from_toml("[slave]\ncurrent_limit = 8.0\n").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("current_limit"), "{msg}");
        assert!(
            matches!(&err, ConfigError::Parse { field, .. } if field == "slave.current_limit"),
            "{err}"
        );
    }

    /// The keys of each table as the defaults serialise them: every name a user may write.
    fn tables() -> toml::Table {
        toml::from_str(&toml::to_string(&ModelConfig::default()).unwrap()).unwrap()
    }

    #[test]
    fn an_unknown_field_lists_every_field_of_its_table() {
        let tables = tables();
        assert!(tables.len() >= 15, "{}", tables.len());
        for (table, fields) in &tables {
            let doc = format!("[{table}]\nzzz = 1\n");
            let err = ModelConfig::from_toml(&doc).unwrap_err();
            let ConfigError::Parse { field, message } = &err else {
                panic!("{err}")
            };
            assert_eq!(field, &format!("{table}.zzz"));
            let (head, rest) = message.split_once(" are: ").expect(message);
            assert_eq!(
                head,
                format!("unknown field 'zzz'; the fields of [{table}]")
            );
            let (list, quote) = rest.rsplit_once(" (at line 2: ").expect(message);
            let names: Vec<&str> = list.split(", ").collect();
            // Every name the defaults write (an optional field without a default is not
            // written, and is listed too), none cut.
            for name in fields.as_table().unwrap().keys() {
                assert!(names.contains(&name.as_str()), "{name}: {message}");
            }
            assert_eq!(quote, "`zzz = 1`)");
        }
        let err = ModelConfig::from_toml("[bonee]\nsite = 1\n").unwrap_err();
        let names: Vec<&str> = tables.keys().map(|k| k.as_str()).collect();
        assert!(
            err.to_string()
                .starts_with("config_toml: unknown table 'bonee'; the tables are: ")
                && names
                    .iter()
                    .all(|n| err.to_string().contains(&format!(" {n},"))
                        || err.to_string().contains(&format!(" {n} ("))),
            "{err}"
        );
    }

    #[test]
    fn a_huge_unknown_key_is_cut_and_the_names_stay_whole() {
        // The server's statuses hold 1024 bytes: the names must fit after the user's key.
        for (table, fields) in &tables() {
            let key = "k".repeat(1 << 20);
            let err = ModelConfig::from_toml(&format!("[{table}]\n{key} = 1\n")).unwrap_err();
            let msg = err.to_string();
            assert!(msg.len() < 1024, "[{table}]: {} bytes", msg.len());
            for name in fields.as_table().unwrap().keys() {
                assert!(msg.contains(&format!(" {name}")), "[{table}] {name}: {msg}");
            }
        }
    }

    #[test]
    fn a_wrong_type_or_an_empty_value_names_the_dotted_key() {
        let err = ModelConfig::from_toml("[slave]\ncurrent_limit_a = \"ten\"\n").unwrap_err();
        assert!(
            matches!(&err, ConfigError::Parse { field, .. } if field == "slave.current_limit_a"),
            "{err}"
        );
        assert!(err.to_string().contains("line 2"), "{err}");
        let err = ModelConfig::from_toml("[bone]\nsite = \n").unwrap_err();
        assert!(
            matches!(&err, ConfigError::Parse { field, message } if field == "bone.site" && !message.is_empty()),
            "{err}"
        );
    }

    #[test]
    fn a_huge_value_is_not_quoted_back_in_full() {
        let doc = format!("[bone]\nsite = \"{}\"\n", "x".repeat(3 << 20));
        let msg = ModelConfig::from_toml(&doc).unwrap_err().to_string();
        assert!(
            msg.len() < 1000 && msg.starts_with("bone.site"),
            "{} bytes: {:.200}",
            msg.len(),
            msg
        );
    }

    #[test]
    fn nan_is_out_of_range() {
        let mut cfg = ModelConfig::default();
        cfg.thermal.heat_fraction = f64::NAN;
        assert!(cfg
            .validate()
            .unwrap_err()
            .to_string()
            .contains("thermal.heat_fraction"));
    }

    #[test]
    fn timing_must_nest() {
        let err = ModelConfig::from_toml("[timing]\nhaptic_period_s = 0.00105\n").unwrap_err();
        assert!(err.to_string().contains("timing.haptic_period_s"), "{err}");
    }

    #[test]
    fn an_error_names_its_field_once_and_its_reason_not_at_all() {
        for (doc, field) in [
            (
                "[timing]\nhaptic_period_s = 0.00105\n",
                "timing.haptic_period_s",
            ),
            ("[slave]\ncurrent_limit_a = -1.0\n", "slave.current_limit_a"),
            ("[bone]\nsite = 3\n", "bone.site"),
        ] {
            let err = ModelConfig::from_toml(doc).unwrap_err();
            assert_eq!(err.field(), field);
            assert_eq!(err.to_string().matches(field).count(), 1, "{err}");
            assert!(!err.reason().contains(field), "{}", err.reason());
        }
    }
}
