//! The merge: from the tasks' latest accepted snapshots to the documents users
//! read, the merged results ([`ResultsDoc`]), the per-task curves
//! ([`TaskCurvesDoc`]) and the progress ([`StatusDoc`]). Pure: the rows come from
//! the queue ([`crate::queue`]), which reads them in one transaction.
//!
//! Two runs of the same spec give the same documents, bit for bit, however they
//! were interrupted: each task's snapshot is a pure function of its seeds and
//! simulated time, and tasks are merged in task-id order.

use anyhow::{Context, Result};
use schemas::{
    GridPoint, HistDoc, PointExtra, PointStatus, ResultPoint, ResultsDoc, StatusDoc, TaskCounts, TaskCurve,
    TaskSnapshot,
};
use sim_core::MsdAccumulator;
use sim_core::observables::{ensemble_rows, standard_error};

/// One task as the merge sees it (the queue reads these, in task-id order).
#[derive(Clone, Debug)]
pub struct TaskRow {
    pub task_id: u64,
    pub point_id: usize,
    pub state: String,
    pub simulated_time: f64,
    pub d_estimate: Option<f64>,
    pub snapshot: Option<String>,
}

/// The long-time diffusion coefficient of one task: the mean of `MSD(t) / (4 t)`
/// over the TA lags in the last decade of lags that have data (`t >= t_last / 10`).
/// The campaign's estimate at a point is the mean over its tasks, and its error
/// the standard error of that mean across tasks (independent disorders).
pub fn long_time_d(ta: &MsdAccumulator) -> Option<f64> {
    let msd = ta.msd();
    let last = (0..msd.len()).rev().find(|&k| ta.totals(k).count > 0 && msd[k].is_finite())?;
    let t_last = ta.taus[last];
    let ds: Vec<f64> = (0..=last)
        .filter(|&k| ta.taus[k] >= t_last / 10.0 && ta.totals(k).count > 0 && msd[k].is_finite())
        .map(|k| msd[k] / (4.0 * ta.taus[k]))
        .collect();
    (!ds.is_empty()).then(|| ds.iter().sum::<f64>() / ds.len() as f64)
}

/// The point order of every document: by radius (inf last), then density.
pub fn point_order(points: &[GridPoint]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        let (pa, pb) = (points[a], points[b]);
        pa.radius.value().total_cmp(&pb.radius.value()).then(pa.density.total_cmp(&pb.density))
    });
    order
}

/// The progress document from every task's row (snapshots not needed).
pub fn status_doc(campaign: String, points: &[GridPoint], rows: &[TaskRow], events: u64) -> StatusDoc {
    let mut counts = vec![TaskCounts::default(); points.len()];
    let mut time = vec![0.0f64; points.len()];
    let mut ds: Vec<Vec<f64>> = vec![Vec::new(); points.len()];
    let mut tasks = TaskCounts::default();
    for r in rows {
        counts[r.point_id].add(&r.state, 1);
        tasks.add(&r.state, 1);
        time[r.point_id] += r.simulated_time;
        if let Some(d) = r.d_estimate {
            ds[r.point_id].push(d);
        }
    }
    let points = point_order(points)
        .into_iter()
        .map(|i| {
            let (p, c, d) = (points[i], counts[i], &ds[i]);
            PointStatus {
                density: p.density,
                radius: p.radius,
                queued: c.queued,
                running: c.running,
                done: c.done,
                failed: c.failed,
                simulated_time: time[i],
                d_estimate: (!d.is_empty()).then(|| d.iter().sum::<f64>() / d.len() as f64),
                d_err: standard_error(d),
            }
        })
        .collect();
    StatusDoc {
        schema: StatusDoc::SCHEMA.to_string(),
        campaign,
        tasks,
        events,
        points,
        slurm_jobs: None,
        provenance: None,
    }
}

/// Each task's latest snapshot, parsed, with the task's id, grid point and state.
fn snapshots(rows: Vec<TaskRow>) -> Result<Vec<(TaskRow, TaskSnapshot)>> {
    rows.into_iter()
        .filter_map(|mut r| {
            let text = r.snapshot.take()?;
            Some(
                TaskSnapshot::from_json(&text)
                    .with_context(|| format!("task {}: stored snapshot does not parse", r.task_id))
                    .map(|s| (r, s)),
            )
        })
        .collect()
}

/// The merged results: per grid point, the EA and TA MSD over its tasks' latest
/// snapshots (finished or not), with the standard error across tasks, and their
/// displacement histograms summed.
pub fn results_doc(campaign: String, points: &[GridPoint], rows: Vec<TaskRow>) -> Result<ResultsDoc> {
    let mut done = vec![0u64; points.len()];
    for r in rows.iter().filter(|r| r.state == "done") {
        done[r.point_id] += 1;
    }
    let mut snaps: Vec<Vec<TaskSnapshot>> = (0..points.len()).map(|_| Vec::new()).collect();
    for (r, s) in snapshots(rows)? {
        snaps[r.point_id].push(s);
    }
    let points = point_order(points)
        .into_iter()
        .map(|i| {
            let s = &snaps[i];
            let ea: Vec<&MsdAccumulator> = s.iter().map(|x| &x.ea).collect();
            let ta: Vec<&MsdAccumulator> = s.iter().map(|x| &x.ta).collect();
            let hist = HistDoc::summed(&ea, &ta)
                .with_context(|| format!("grid point {}: its tasks' stored snapshots do not merge", points[i]))?;
            Ok(ResultPoint {
                density: points[i].density,
                radius: points[i].radius,
                tasks_done: done[i],
                tracers: s.iter().map(|x| x.counters.tracers as u64).sum(),
                ea: ensemble_rows(&ea),
                ta: ensemble_rows(&ta),
                hist,
            })
        })
        .collect::<Result<_>>()?;
    Ok(ResultsDoc { schema: ResultsDoc::SCHEMA.to_string(), campaign, points, provenance: None })
}

/// Each task's TA curve (its latest snapshot, as one group) and, per grid point,
/// the fraction of its tracers that never collided: what the report needs beyond
/// the merged results.
pub fn task_curves(points: &[GridPoint], rows: Vec<TaskRow>) -> Result<(Vec<TaskCurve>, Vec<PointExtra>)> {
    let mut never = vec![(0u64, 0u64); points.len()];
    let mut curves = Vec::new();
    for (r, snap) in snapshots(rows)? {
        let p = points[r.point_id];
        never[r.point_id].0 += snap.counters.never_collided as u64;
        never[r.point_id].1 += snap.counters.tracers as u64;
        curves.push(TaskCurve {
            task_id: r.task_id,
            density: p.density,
            radius: p.radius,
            ta: ensemble_rows(&[&snap.ta]),
        });
    }
    let extras = point_order(points)
        .into_iter()
        .filter(|&i| never[i].1 > 0)
        .map(|i| PointExtra {
            density: points[i].density,
            radius: points[i].radius,
            never_collided_fraction: never[i].0 as f64 / never[i].1 as f64,
        })
        .collect();
    Ok((curves, extras))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_core::Radius;

    #[test]
    fn d_from_a_diffusive_msd() {
        let taus: Vec<f64> = (0..30).map(|k| 0.01 * 10f64.powf(k as f64 / 5.0)).collect();
        let mut acc = MsdAccumulator::new(taus.clone(), Radius::Infinite);
        for (k, &t) in taus.iter().enumerate() {
            if t > 500.0 {
                continue; // lags beyond the run have no data
            }
            acc.lags[k].add(4.0 * 0.25 * t);
            acc.lags[k].add(4.0 * 0.25 * t);
        }
        let d = long_time_d(&acc).unwrap();
        assert!((d - 0.25).abs() < 1e-12, "{d}");
        assert_eq!(long_time_d(&MsdAccumulator::new(taus, Radius::Infinite)), None);
    }
}
