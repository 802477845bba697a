//! The `provenance` of the documents this binary prints or writes
//! ([`schemas::Provenance`]): the campaign's facts from its folder's spec copy, and
//! this build's version and git commit ([`crate::BUILD`]).

use schemas::{CampaignSpec, Provenance};
use std::path::Path;

/// The provenance of a document of the campaign in `dir`; the build's alone if its
/// spec copy cannot be read (the campaign's own name, `campaign`, is kept then).
pub fn of_folder(dir: &Path, campaign: &str) -> Provenance {
    let spec = std::fs::read_to_string(dir.join(coordinator::folder::SPEC_COPY))
        .ok()
        .and_then(|text| CampaignSpec::from_toml(&text).ok());
    match spec {
        Some(spec) => Provenance::of_campaign(&spec, crate::BUILD),
        None => Provenance { campaign: Some(campaign.to_string()), ..Provenance::of_build(crate::BUILD) },
    }
}
