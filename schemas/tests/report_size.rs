//! The bound on a report's size (`ReportSize`, what `meander init` checks
//! `tracers_per_task` against) holds for real reports, as the worker writes them, at
//! every point of a run and over lag grids, rules, densities and radii; and it is
//! within 2.25x of the largest report seen (numbers that stay short, such as zero
//! sums, are counted at their longest, and a lag's displacement histogram may fill
//! every bin up to its lag, where an orbiting tracer fills one: 1.6-1.8x without
//! histograms, 1.75-2.1x with them), so `init` never refuses a task whose reports
//! take less than 44 % of what the coordinator reads.

use schemas::{CampaignSpec, MAX_BODY_BYTES, ReportRequest, ReportSize, TaskCheckpoint, TaskSnapshot};
use sim_core::seeds::SplitMix64;
use sim_core::{NoObserver, RunLimit, RunStatus};

fn spec(rule: &str, time: f64, lags: u32, density: f64, radius: &str, tracers: u32) -> CampaignSpec {
    CampaignSpec::from_toml(&format!(
        "name='t'\nrule='{rule}'\ntime={time:e}\nlags_per_decade={lags}\n[grid]\ndensity=[{density}]\n\
         radius=[{radius}]\nseeds=1\n[run]\ntracers_per_task={tracers}\n"
    ))
    .expect("a valid spec")
}

/// The body of a report of the task's tracers as they are now, written as the
/// worker writes it.
fn report_body(task_id: u64, tracers: &[sim_core::Tracer], seq: u64) -> usize {
    let report = ReportRequest {
        lease_id: "0123456789abcdef0123456789abcdef".into(),
        task_id,
        seq,
        snapshot: TaskSnapshot::of(task_id, tracers).expect("tracers"),
        checkpoint: TaskCheckpoint::new(task_id, tracers.to_vec()).to_json(),
        done: tracers.iter().all(|t| t.is_finished()),
    };
    serde_json::to_vec(&report).expect("serialises").len()
}

#[test]
fn reports_stay_within_their_bound() {
    let mut rng = SplitMix64::new(8);
    let configs = [
        ("wall-follow", 2e4, 10, 0.3, "1"),
        ("wall-follow", 1e5, 10, 1.2, "0.5"),
        ("specular", 5e4, 20, 0.05, "inf"),
        ("wall-follow", 1e3, 50, 0.01, "3"),
        ("specular", 2e4, 3, 0.6, "0.2"),
    ];
    for (rule, time, lags, density, radius) in configs {
        let spec = spec(rule, time, lags, density, radius, 3);
        let point = spec.points()[0];
        let task = spec.task_spec(0, point, 0);
        let bound = ReportSize::of(&spec.params(point));
        let mut tracers: Vec<_> = (0..task.tracers).map(|j| task.new_tracer(j).expect("a start")).collect();
        let mut largest = 0;
        for seq in 0.. {
            let now: Vec<_> = tracers.iter().map(|(t, _)| t.clone()).collect();
            let body = report_body(task.task_id, &now, seq);
            assert!(
                body as u64 <= bound.body(task.tracers),
                "{rule} T={time} lags={lags} n={density} R={radius}: a report of {body} bytes, over its bound {bound:?}"
            );
            largest = largest.max(body);
            if now.iter().all(|t| t.is_finished()) {
                break;
            }
            for (t, cache) in &mut tracers {
                let limit = RunLimit { until: None, max_events: Some((rng.next_f64() * 3000.0) as u64) };
                let _: RunStatus = t.run(cache, limit, &mut NoObserver);
            }
        }
        let ratio = bound.body(task.tracers) as f64 / largest as f64;
        println!("{rule} T={time} lags={lags} n={density} R={radius}: largest report {largest} B, bound {ratio:.2}x");
        assert!(ratio < 2.25, "{rule} T={time} lags={lags}: bound {ratio:.2}x the largest report");
    }
}

#[test]
fn init_refuses_tasks_whose_reports_would_not_fit() {
    // The default lag grid at T = 1e9: the largest number that fits is accepted, one
    // more is refused with the number that fits and what to change.
    let probe = spec("wall-follow", 1e9, 10, 0.3, "1", 1);
    let fit = ReportSize::of(&probe.params(probe.points()[0])).max_tracers();
    println!("{fit} tracers fit at T = 1e9, 10 lags per decade");
    assert!((200..5_000).contains(&fit), "{fit} tracers fit in {MAX_BODY_BYTES} bytes");
    assert_eq!(spec("wall-follow", 1e9, 10, 0.3, "1", fit as u32).check_reports_fit(), Ok(()));
    let text = format!(
        "name='t'\nrule='wall-follow'\ntime=1e9\n[grid]\ndensity=[0.01, 0.3]\nradius=[1]\nseeds=1\n[run]\n\
         tracers_per_task={}\n",
        fit + 1
    );
    // A stored spec still parses (a campaign made before the check opens), but a new
    // campaign is refused.
    let crowded = CampaignSpec::from_toml(&text).expect("a spec that parses");
    let refused = crowded.check_reports_fit().expect_err("one tracer too many").to_string();
    assert!(refused.contains("run.tracers_per_task") && refused.contains(&format!("at most {fit} ")), "{refused}");
    assert!(refused.contains("grid.seeds") && refused.contains("lags_per_decade"), "{refused}");
}
