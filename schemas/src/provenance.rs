//! What produced a document: the `provenance` object that every JSON document
//! `meander` writes carries beside its own keys (an addition: no schema string
//! changes for it, and readers that do not know it may ignore it), and that the
//! report's summary, HTML page and figure captions repeat.
//!
//! The campaign's facts (name, rule, T, box, master seed, lags per decade) are
//! there when the document comes from a campaign or a run with those parameters;
//! the build's (meander's version and git commit) always.

use crate::spec::CampaignSpec;
use serde::{Deserialize, Serialize};
use sim_core::Geometry;

/// The program that wrote a document: its version and the git commit it was built
/// from ("unknown" when built outside a git checkout).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Build {
    pub version: &'static str,
    pub git_commit: &'static str,
}

/// See the module doc. Absent facts are left out of the JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Provenance {
    /// `meander VERSION (COMMIT)`.
    pub generator: String,
    pub version: String,
    pub git_commit: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub campaign: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rule: Option<String>,
    /// Simulated time per tracer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    #[serde(rename = "box", default, skip_serializing_if = "Option::is_none")]
    pub geometry: Option<Geometry>,
    /// The master seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lags_per_decade: Option<u32>,
}

impl Provenance {
    /// A document of the build alone (a benchmark, a percolation estimate).
    pub fn of_build(build: Build) -> Provenance {
        Provenance {
            generator: format!("meander {} ({})", build.version, build.git_commit),
            version: build.version.to_string(),
            git_commit: build.git_commit.to_string(),
            ..Provenance::default()
        }
    }

    /// A document of a campaign.
    pub fn of_campaign(spec: &CampaignSpec, build: Build) -> Provenance {
        Provenance {
            campaign: Some(spec.name.clone()),
            rule: Some(spec.rule.name().to_string()),
            time: Some(spec.time),
            geometry: Some(spec.geometry),
            seed: Some(spec.seed),
            lags_per_decade: Some(spec.lags_per_decade),
            ..Provenance::of_build(build)
        }
    }

    /// One line for people: a caption, a footer.
    pub fn line(&self) -> String {
        let mut parts = Vec::new();
        if let Some(c) = &self.campaign {
            parts.push(format!("campaign {c}"));
        }
        if let Some(r) = &self.rule {
            parts.push(format!("rule {r}"));
        }
        if let Some(t) = self.time {
            parts.push(format!("T = {t}"));
        }
        if let Some(g) = &self.geometry {
            parts.push(format!("box {g}"));
        }
        if let Some(s) = self.seed {
            parts.push(format!("seed {s}"));
        }
        if let Some(k) = self.lags_per_decade {
            parts.push(format!("{k} lags/decade"));
        }
        parts.push(self.generator.clone());
        parts.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BUILD: Build = Build { version: "0.1.0", git_commit: "abc123" };

    #[test]
    fn a_campaign_provenance_names_every_fact_and_a_build_one_only_the_build() {
        let spec = CampaignSpec::from_toml(
            "name = \"p\"\nrule = \"wall-follow\"\ntime = 1e6\nbox = 40\nseed = 7\nlags_per_decade = 5\n[grid]\ndensity = [0.1]\nradius = [1.0]\nseeds = 1\n",
        )
        .expect("spec");
        let p = Provenance::of_campaign(&spec, BUILD);
        let v = serde_json::to_value(&p).expect("json");
        assert_eq!(v["campaign"], "p");
        assert_eq!(v["rule"], "wall-follow");
        assert_eq!(v["time"], 1e6);
        assert_eq!(v["box"], 40.0);
        assert_eq!((v["seed"].as_u64(), v["lags_per_decade"].as_u64()), (Some(7), Some(5)));
        assert_eq!((v["version"].as_str(), v["git_commit"].as_str()), (Some("0.1.0"), Some("abc123")));
        assert_eq!(
            p.line(),
            "campaign p, rule wall-follow, T = 1000000, box 40, seed 7, 5 lags/decade, meander 0.1.0 (abc123)"
        );
        let back: Provenance = serde_json::from_value(v).expect("back");
        assert_eq!(back, p);
        let only = serde_json::to_value(Provenance::of_build(BUILD)).expect("json");
        assert_eq!(only.as_object().map(|o| o.len()), Some(3), "{only}");
    }
}
