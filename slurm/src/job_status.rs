//! A campaign's recorded SLURM jobs as SLURM sees them now: one state per job or
//! array element, for `meander status` (its `slurm_jobs` and its table lines).

use crate::command::{SlurmCli, SlurmCommands};
use crate::jobs::QueueEntry;
use schemas::{RecordedJob, SlurmJobStatus};
use std::collections::BTreeMap;

/// The recorded jobs' states, element by element; the error is why squeue could not
/// be asked (the states are then `UNKNOWN`).
pub fn job_states(recorded: &[RecordedJob], slurm: &dyn SlurmCommands) -> (Vec<SlurmJobStatus>, Option<String>) {
    let ids: Vec<u64> = recorded.iter().map(|j| j.job_id).collect();
    let (entries, err) = match slurm.squeue(&ids) {
        Ok(e) => (e, None),
        Err(e) => (Vec::new(), Some(e.to_string())),
    };
    let mut out = Vec::new();
    for j in recorded {
        let mine: Vec<&QueueEntry> = entries.iter().filter(|q| q.job.job_id == j.job_id).collect();
        if mine.is_empty() {
            let state = if err.is_some() { "UNKNOWN" } else { "ENDED" };
            out.push(SlurmJobStatus { job_id: j.job_id.to_string(), state: state.into(), kind: j.kind.clone() });
        }
        for q in mine {
            out.push(SlurmJobStatus { job_id: q.job.to_string(), state: q.state.to_string(), kind: j.kind.clone() });
        }
    }
    (out, err)
}

/// For `meander status`: the campaign's SLURM jobs, or `None` if it has none.
pub fn status_section(recorded: &[RecordedJob]) -> Option<(Vec<SlurmJobStatus>, Option<String>)> {
    if recorded.is_empty() {
        return None;
    }
    Some(job_states(recorded, &SlurmCli::new()))
}

/// The table lines of the status section.
pub fn status_lines(jobs: &[SlurmJobStatus], err: Option<&str>) -> Vec<String> {
    let mut by_state: BTreeMap<&str, u64> = BTreeMap::new();
    for j in jobs {
        *by_state.entry(j.state.as_str()).or_default() += 1;
    }
    let summary: Vec<String> = by_state.iter().map(|(s, n)| format!("{n} {s}")).collect();
    let mut lines = vec![format!("SLURM jobs: {}", summary.join(", "))];
    if let Some(e) = err {
        lines.push(format!("  (squeue failed: {e})"));
    }
    for j in jobs {
        lines.push(format!("  {:<20} {:<12} {}", j.job_id, j.state, j.kind));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fake::{FakeSlurm, queue_entry as entry};

    #[test]
    fn job_states_per_element_and_forgotten_jobs() {
        let fake = FakeSlurm::default();
        *fake.queue.borrow_mut() =
            vec![entry("100_0", "RUNNING"), entry("100_[1-2]", "PENDING"), entry("102", "RUNNING")];
        let recorded = [
            RecordedJob { job_id: 100, kind: "worker".into(), array_size: 3 },
            RecordedJob { job_id: 101, kind: "worker".into(), array_size: 1 },
            RecordedJob { job_id: 102, kind: "coordinator".into(), array_size: 1 },
        ];
        let (states, err) = job_states(&recorded, &fake);
        assert_eq!(err, None);
        let got: Vec<(&str, &str)> = states.iter().map(|s| (s.job_id.as_str(), s.state.as_str())).collect();
        assert_eq!(got, vec![("100_0", "RUNNING"), ("100_[1-2]", "PENDING"), ("101", "ENDED"), ("102", "RUNNING")]);
        let lines = status_lines(&states, None);
        assert_eq!(lines[0], "SLURM jobs: 1 ENDED, 1 PENDING, 2 RUNNING");
        assert_eq!(lines.len(), 1 + 4);
    }
}
