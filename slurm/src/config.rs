//! Reading `scontrol show config`: `Key = Value` lines into a map.
//!
//! Lines without `=` (the "Configuration data as of ..." banner, section titles, the
//! final "Slurmctld(primary) at ... is UP") are skipped. The first occurrence of a key
//! wins. The accessors give SLURM's own defaults when a key is absent. It runs no
//! command: the caller hands it the text.

use std::collections::BTreeMap;

/// SLURM's default `MaxArraySize`: indices 0..=1000.
pub const DEFAULT_MAX_ARRAY_SIZE: u64 = 1001;
/// SLURM's default `MaxJobCount`.
pub const DEFAULT_MAX_JOB_COUNT: u64 = 10_000;

/// A value of the configuration is not what it should be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// The key is there, but its value is not a whole number.
    #[error("scontrol show config: {key} = {value:?} is not a whole number")]
    NotANumber { key: String, value: String },
}

/// The parsed output of `scontrol show config`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SlurmConfig {
    entries: BTreeMap<String, String>,
}

impl SlurmConfig {
    /// Parses the text `scontrol show config` prints. Never fails: unknown lines are
    /// skipped.
    pub fn parse(text: &str) -> Self {
        let mut entries = BTreeMap::new();
        for line in text.lines() {
            let Some((key, value)) = line.split_once('=') else {
                continue;
            };
            let key = key.trim();
            if key.is_empty() || key.contains(char::is_whitespace) {
                continue;
            }
            entries.entry(key.to_owned()).or_insert_with(|| value.trim().to_owned());
        }
        Self { entries }
    }

    /// The raw value of `key`, if present.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.entries.get(key).map(String::as_str)
    }

    /// All entries, sorted by key.
    pub fn entries(&self) -> &BTreeMap<String, String> {
        &self.entries
    }

    fn number(&self, key: &str, default: u64) -> Result<u64, ConfigError> {
        match self.get(key) {
            None => Ok(default),
            Some(value) => {
                // Some versions print units after numbers ("300 sec"); take the number.
                let first = value.split_whitespace().next().unwrap_or("");
                first.parse().map_err(|_| ConfigError::NotANumber { key: key.to_owned(), value: value.to_owned() })
            }
        }
    }

    /// `MaxArraySize`: array indices must be below it (1001 if absent).
    pub fn max_array_size(&self) -> Result<u64, ConfigError> {
        self.number("MaxArraySize", DEFAULT_MAX_ARRAY_SIZE)
    }

    /// `MaxJobCount`: how many jobs (each array element counts) the controller holds
    /// (10000 if absent).
    pub fn max_job_count(&self) -> Result<u64, ConfigError> {
        self.number("MaxJobCount", DEFAULT_MAX_JOB_COUNT)
    }

    /// `SLURM_VERSION`, e.g. `22.05.8`.
    pub fn version(&self) -> Option<&str> {
        self.get("SLURM_VERSION")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const REAL: &str = include_str!("../tests/fixtures/scontrol_show_config_22.05.txt");
    const SMALL: &str = include_str!("../tests/fixtures/scontrol_show_config_small_arrays.txt");
    const BARE: &str = include_str!("../tests/fixtures/scontrol_show_config_no_limits.txt");

    #[test]
    fn real_output_of_slurm_22_05() {
        let c = SlurmConfig::parse(REAL);
        assert_eq!(c.max_array_size(), Ok(1001));
        assert_eq!(c.max_job_count(), Ok(10_000));
        assert_eq!(c.version(), Some("22.05.8"));
        assert_eq!(c.get("SchedulerParameters"), Some("batch_sched_delay=0"));
        assert_eq!(c.get("ProctrackType"), Some("proctrack/pgid"));
        assert_eq!(c.get("Slurmctld(primary) at vm is UP"), None);
    }

    #[test]
    fn small_max_array_size_drives_the_split() {
        let c = SlurmConfig::parse(SMALL);
        assert_eq!(c.max_array_size(), Ok(4));
        assert_eq!(c.max_job_count(), Ok(50));
        let chunks = crate::split_array(10, c.max_array_size().unwrap_or(0));
        assert_eq!(chunks, Ok(vec![(0, 3), (0, 3), (0, 1)]));
    }

    #[test]
    fn absent_keys_give_slurm_defaults() {
        let c = SlurmConfig::parse(BARE);
        assert_eq!(c.max_array_size(), Ok(DEFAULT_MAX_ARRAY_SIZE));
        assert_eq!(c.max_job_count(), Ok(DEFAULT_MAX_JOB_COUNT));
        assert_eq!(SlurmConfig::parse("").max_array_size(), Ok(1001));
    }

    #[test]
    fn bad_numbers_are_errors() {
        let c = SlurmConfig::parse("MaxArraySize            = lots\n");
        assert!(matches!(
            c.max_array_size(),
            Err(ConfigError::NotANumber { ref key, .. }) if key == "MaxArraySize"
        ));
    }
}
