//! Damaged checkpoints: real checkpoints of a short run at (n* = 0.3, R = 1), each
//! with a few numbers, vectors or sub-documents changed (seeded, so always the same
//! set), that still parse as the task's. Each must be refused by
//! `TaskCheckpoint::from_json_for` (the coordinator's check of a report and the
//! worker's before it resumes), or be merged and read out as the coordinator does
//! and resume and run without panicking, running away, or the swimmer ever being
//! inside a disc. Before the resume check, this found index panics in the sampler
//! (a queue entry or a long lag's index out of range, an emptied ring), hangs (a
//! long lag's spacing set to 0), and swimmers inside discs (samples in the past, a
//! slide moved off its disc, a time beyond the run).

use schemas::{CampaignSpec, TaskCheckpoint, TaskSnapshot, TaskSpec};
use sim_core::math::{Time, Vec2};
use sim_core::observables::ensemble_rows;
use sim_core::seeds::SplitMix64;
use sim_core::tracer::{EventKind, Observer, clearance};
use sim_core::{CellCache, NoObserver, Obstacle, RunLimit};
use std::sync::mpsc;
use std::time::Duration;

/// Events each tracer of an accepted checkpoint runs.
const EVENTS: u64 = 1500;
/// Random mutations (on top of the targeted ones).
const RANDOM_MUTATIONS: usize = 500;

/// A value of the checkpoint's JSON text, with where it lies in the text.
#[derive(Clone, Debug)]
enum Value {
    Object(Vec<(String, Node)>),
    Array(Vec<Node>),
    Number,
    Text,
    Bool,
    Null,
}

#[derive(Clone, Debug)]
struct Node {
    value: Value,
    span: (usize, usize),
}

/// Just enough of a JSON reader to find every value of serde_json's compact output.
fn parse(s: &[u8], i: &mut usize) -> Node {
    let start = *i;
    let value = match s[*i] {
        b'{' | b'[' => {
            let object = s[*i] == b'{';
            *i += 1;
            let (mut fields, mut items) = (Vec::new(), Vec::new());
            while s[*i] != b'}' && s[*i] != b']' {
                if object {
                    let key = parse(s, i).span;
                    *i += 1; // ':'
                    let name = String::from_utf8_lossy(&s[key.0 + 1..key.1 - 1]).into_owned();
                    fields.push((name, parse(s, i)));
                } else {
                    items.push(parse(s, i));
                }
                if s[*i] == b',' {
                    *i += 1;
                }
            }
            *i += 1;
            if object { Value::Object(fields) } else { Value::Array(items) }
        }
        b'"' => {
            *i += 1;
            while s[*i] != b'"' {
                *i += if s[*i] == b'\\' { 2 } else { 1 };
            }
            *i += 1;
            Value::Text
        }
        b't' | b'f' => {
            *i += if s[*i] == b't' { 4 } else { 5 };
            Value::Bool
        }
        b'n' => {
            *i += 4;
            Value::Null
        }
        _ => {
            while *i < s.len() && b"+-0123456789.eE".contains(&s[*i]) {
                *i += 1;
            }
            Value::Number
        }
    };
    Node { value, span: (start, *i) }
}

/// Every value with its path (`.tracers.2.sampler.queue.7.0.hi`).
fn walk(n: &Node, path: String, out: &mut Vec<(String, Node)>) {
    match &n.value {
        Value::Object(fields) => fields.iter().for_each(|(k, v)| walk(v, format!("{path}.{k}"), out)),
        Value::Array(items) => items.iter().enumerate().for_each(|(i, v)| walk(v, format!("{path}.{i}"), out)),
        _ => {}
    }
    out.push((path, n.clone()));
}

fn last_key(path: &str) -> &str {
    let k = path.rsplit('.').next().unwrap_or("");
    if k.bytes().all(|b| b.is_ascii_digit()) { "#" } else { k }
}

struct Mutator(SplitMix64);

impl Mutator {
    fn below(&mut self, n: usize) -> usize {
        (self.0.next_u64() % n.max(1) as u64) as usize
    }

    fn pick<T: Clone>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len())].clone()
    }

    /// A replacement for a number: extremes, neighbours, and random values.
    fn number(&mut self, original: &str) -> String {
        if original.contains(['.', 'e', 'E']) {
            let x: f64 = original.parse().unwrap_or(0.0);
            let r = 20.0 * self.0.next_f64() - 10.0;
            let choices =
                [1e308, -1e308, 0.0, -0.0, 5e-324, 1e15, -1e15, x * (1.0 + 1e-12), x * (1.0 + 1e-6), 1.5 * x, -x];
            let more = [x + 1.0, x - 1.0, x + 1e-3, x - 1e-9, r, f64::MAX];
            format!("{:?}", self.pick(&[&choices[..], &more[..]].concat()))
        } else {
            let x: i128 = original.parse().unwrap_or(0);
            let random = self.0.next_u64();
            let choices = [
                0,
                1,
                -1,
                u64::MAX as i128,
                u32::MAX as i128,
                1 << 32,
                i64::MAX as i128,
                x.saturating_add(1),
                x.saturating_sub(1),
            ];
            let more = [x.saturating_mul(2), x / 2, random as i128, (random % 100) as i128];
            self.pick(&[&choices[..], &more[..]].concat()).to_string()
        }
    }

    /// One change inside the tracers of `text`, described, and the text it gives.
    /// `within` narrows it to paths containing that string.
    fn mutate(&mut self, text: &str, within: &str) -> Option<(String, String)> {
        let mut nodes = Vec::new();
        walk(&parse(text.as_bytes(), &mut 0), String::new(), &mut nodes);
        nodes.retain(|(p, _)| p.starts_with(".tracers.") && p.contains(within));
        for _ in 0..if nodes.is_empty() { 0 } else { 100 } {
            let (path, node) = self.pick(&nodes);
            let (a, b) = node.span;
            let original = &text[a..b];
            let (what, replacement) = match &node.value {
                Value::Number => ("number", self.number(original)),
                Value::Bool => ("flip", if original == "true" { "false" } else { "true" }.to_string()),
                Value::Array(items) if self.below(10) < 7 => {
                    let mut items: Vec<&str> = items.iter().map(|n| &text[n.span.0..n.span.1]).collect();
                    let what = match (self.below(5), items.len()) {
                        (_, 0) => continue,
                        (0, n) => {
                            items.remove(self.below(n));
                            "remove from"
                        }
                        (1, n) => {
                            let copy = items[self.below(n)];
                            items.insert(self.below(n + 1), copy);
                            "duplicate in"
                        }
                        (2, _) => {
                            items.clear();
                            "empty"
                        }
                        (3, n) => {
                            items.swap(self.below(n), self.below(n));
                            "swap in"
                        }
                        (_, n) => {
                            items.truncate(self.below(n));
                            "truncate"
                        }
                    };
                    (what, format!("[{}]", items.join(",")))
                }
                _ => {
                    // Another value of the same name (another tracer's segment,
                    // another disc, another queue entry...).
                    let key = last_key(&path);
                    let same: Vec<&(String, Node)> = nodes
                        .iter()
                        .filter(|(p, n)| last_key(p) == key && text[n.span.0..n.span.1] != *original)
                        .collect();
                    if same.is_empty() {
                        continue;
                    }
                    let (c, d) = self.pick(&same).1.span;
                    ("copy another", text[c..d].to_string())
                }
            };
            let mut changed = text.to_string();
            changed.replace_range(a..b, &replacement);
            return Some((format!("{what} {path} ({original:.40} -> {replacement:.40})"), changed));
        }
        None
    }
}

/// The invariant: never inside a disc, at every event and sample.
struct Inside {
    lookup: CellCache,
    first: Option<String>,
}

impl Inside {
    fn check(&mut self, t: f64, p: Vec2, what: &str) {
        let c = if p.is_finite() { clearance(&mut self.lookup, p) } else { f64::NEG_INFINITY };
        if c < -1e-9 && self.first.is_none() {
            self.first = Some(format!("{what} at t = {t:e}, {p:?}, inside a disc by {:e}", -c));
        }
    }
}

impl Observer for Inside {
    fn event(&mut self, t: Time, at: Vec2, _kind: EventKind, _o: Option<&Obstacle>) {
        self.check(t.to_f64(), at, "an event");
    }
    fn sample(&mut self, t: Time, at: Vec2) {
        self.check(t.to_f64(), at, "a sample");
    }
}

#[derive(Debug, PartialEq)]
enum Outcome {
    Refused,
    Ran,
}

/// The coordinator's and the resuming worker's work on a checkpoint: `Err` says
/// what went wrong (a panic is caught and said too).
fn take(text: &str, task: &TaskSpec) -> Result<Outcome, String> {
    let cp = match TaskCheckpoint::from_json_for(text, task) {
        Err(_) => return Ok(Outcome::Refused),
        Ok(cp) => cp,
    };
    // What the check promises of the histograms: at every lag, the pairs the sums count.
    for t in &cp.tracers {
        for acc in [&t.sampler().ea, &t.sampler().ta] {
            let h = acc.hist.as_ref().ok_or("an accepted checkpoint lost its histograms")?;
            if (0..acc.taus.len()).any(|k| h.total(k) != u128::from(acc.totals(k).count)) {
                return Err("an accepted checkpoint's histogram counts other pairs than its sums".into());
            }
        }
    }
    // The coordinator: the snapshot, stored as JSON, read out and merged.
    let snapshot = TaskSnapshot::of(task.task_id, &cp.tracers).map_err(|e| format!("no snapshot: {e}"))?;
    TaskSnapshot::from_json(&snapshot.to_json()).map_err(|e| format!("the snapshot does not read back: {e}"))?;
    let mut merged = snapshot.ta.clone();
    merged.merge(&snapshot.ta).map_err(|e| e.to_string())?;
    let _ = (merged.msd(), ensemble_rows(&[&snapshot.ta, &merged]), ensemble_rows(&[&snapshot.ea]));
    // A worker: every tracer resumed and run.
    for (j, mut tracer) in cp.tracers.into_iter().enumerate() {
        let mut cache = task.cache_for(&tracer);
        let mut inside = Inside { lookup: task.cache_for(&tracer), first: None };
        let (t0, e0) = (tracer.time(), tracer.counters().events);
        if !tracer.is_finished() {
            inside.check(t0, tracer.position(), "the resumed position");
        }
        tracer.run(&mut cache, RunLimit { until: None, max_events: Some(EVENTS) }, &mut inside);
        if !tracer.is_finished() {
            inside.check(tracer.time(), tracer.position(), "the position after the run");
            if tracer.counters().events != e0 + EVENTS {
                return Err(format!("tracer {j} paused after {} events", tracer.counters().events - e0));
            }
        }
        if let Some(what) = inside.first {
            return Err(format!("tracer {j}: {what}"));
        }
    }
    Ok(Outcome::Ran)
}

/// [`take`] under a watchdog (a damaged state could make the simulation run away).
fn take_guarded(text: String, task: TaskSpec) -> Result<Outcome, String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(|| take(&text, &task));
        let _ = tx.send(r.unwrap_or_else(|p| {
            let msg = p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned());
            Err(format!("panicked: {}", msg.unwrap_or_default()))
        }));
    });
    rx.recv_timeout(Duration::from_secs(20)).unwrap_or_else(|_| Err("still running after 20 s".into()))
}

/// Checkpoints of one task at (0.3, 1): paused at a time (mid-flight or
/// mid-slide), after a number of events, and with some tracers finished.
fn checkpoints() -> (TaskSpec, Vec<String>) {
    let spec = CampaignSpec::from_toml(
        "name='t'\nrule='wall-follow'\ntime=2000\n[grid]\ndensity=[0.3]\nradius=[1]\nseeds=1\n[run]\ntracers_per_task=3\n",
    )
    .expect("spec");
    let task = spec.task_spec(0, spec.points()[0], 0);
    let limits = [
        RunLimit { until: Some(3.7), max_events: None },
        RunLimit { until: Some(421.5), max_events: None },
        RunLimit { until: None, max_events: Some(777) },
        RunLimit { until: None, max_events: Some(2500) },
    ];
    let mut texts = Vec::new();
    for (k, limit) in limits.into_iter().enumerate() {
        let tracers = (0..task.tracers)
            .map(|j| {
                let (mut t, mut cache) = task.new_tracer(j).expect("a start");
                // In the last checkpoint, tracer 0 has finished.
                let limit = if k == 3 && j == 0 { RunLimit::default() } else { limit };
                t.run(&mut cache, limit, &mut NoObserver);
                t
            })
            .collect();
        texts.push(TaskCheckpoint::new(task.task_id, tracers).to_json());
    }
    (task, texts)
}

#[test]
fn damaged_checkpoints_are_refused_or_resume_safely() {
    let (task, bases) = checkpoints();
    for base in &bases {
        assert_eq!(take(base, &task), Ok(Outcome::Ran), "an undamaged checkpoint");
    }
    let mut m = Mutator(SplitMix64::new(2026));
    // Targeted: the kinds of damage that broke the simulation, on every checkpoint;
    // then random ones anywhere in the tracers, one to three at a time.
    let targets = [
        ".sampler.queue.",
        ".sampler.long.",
        ".sampler.short_next",
        ".sampler.ea_next",
        ".sampler.origins",
        ".sampler.ta.lags",
        ".sampler.ta.hist",
        ".sampler.ea.hist",
        ".segment.Slide",
        ".segment.Free",
        ".time.",
        ".t0.",
        ".counters",
        ".zero_chain",
        "finished",
    ];
    let mut cases = Vec::new();
    for (b, base) in bases.iter().enumerate() {
        for target in targets {
            for _ in 0..6 {
                cases.push((b, m.mutate(base, target).into_iter().collect::<Vec<_>>()));
            }
        }
    }
    for _ in 0..RANDOM_MUTATIONS {
        let b = m.below(bases.len());
        let mut text = bases[b].clone();
        let mut changes = Vec::new();
        for _ in 0..1 + m.below(3) {
            if let Some((what, t)) = m.mutate(&text, "") {
                changes.push((what, t.clone()));
                text = t;
            }
        }
        cases.push((b, changes));
    }
    let (mut refused, mut ran, mut failures) = (0, 0, Vec::new());
    for (b, changes) in cases {
        let Some(text) = changes.last().map(|c| c.1.clone()) else { continue };
        match take_guarded(text, task.clone()) {
            Ok(Outcome::Refused) => refused += 1,
            Ok(Outcome::Ran) => ran += 1,
            Err(e) => {
                let what: Vec<&str> = changes.iter().map(|c| c.0.as_str()).collect();
                failures.push(format!("checkpoint {b} with {}: {e}", what.join(" and ")));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} damaged checkpoints broke the simulation:\n{}",
        failures.len(),
        failures.join("\n")
    );
    println!("{refused} damaged checkpoints refused, {ran} resumed and ran {EVENTS} events per tracer");
    assert!(refused > 300 && ran > 100, "{refused} refused, {ran} ran: the mutations test too little");
}

#[test]
fn a_changed_random_generator_state_is_accepted() {
    // Any PCG state is a valid generator: the run differs, but is as exact.
    let (task, bases) = checkpoints();
    let mut m = Mutator(SplitMix64::new(7));
    for base in &bases {
        for _ in 0..5 {
            let (what, text) = m.mutate(base, ".rng.").expect("a change");
            if TaskCheckpoint::from_json(&text).is_err() {
                continue; // not a u128 any more
            }
            assert_eq!(take_guarded(text, task.clone()), Ok(Outcome::Ran), "{what}");
        }
    }
}

#[test]
fn histograms_that_do_not_match_their_sums_or_grid_are_refused() {
    let (task, bases) = checkpoints();
    let base = &bases[1];
    let refusal = |text: &str| TaskCheckpoint::from_json_for(text, &task).expect_err("must be refused").to_string();
    // The TA histogram of tracer 0, found in the text.
    let start = base.find("\"hist\":{\"bins_per_decade\":8,\"lags\":[").expect("a histogram");
    let rows_at = start + base[start..].find("\"lags\":[").unwrap() + "\"lags\":[".len();
    // A count raised by one: no longer the lag's pair count.
    let first_pair = rows_at + base[rows_at..].find("[[").unwrap() + 2;
    let comma = first_pair + base[first_pair..].find(',').unwrap();
    let bracket = comma + base[comma..].find(']').unwrap();
    let count: u64 = base[comma + 1..bracket].parse().unwrap();
    let mut raised = base.clone();
    raised.replace_range(comma + 1..bracket, &(count + 1).to_string());
    let why = refusal(&raised);
    assert!(why.contains("hist") && why.contains("pairs at lag"), "{why}");
    // Another bin count per decade than the task's, and no histogram at all.
    let why = refusal(&base.replacen("\"bins_per_decade\":8", "\"bins_per_decade\":9", 1));
    assert!(why.contains("is not a histogram over the bins and lags"), "{why}");
    let end = start + base[start..].find("]}").unwrap() + 2;
    let mut dropped = base.clone();
    dropped.replace_range(start - 1..end, "");
    let why = refusal(&dropped);
    assert!(why.contains("is not a histogram over the bins and lags"), "{why}");
    // One lag fewer than the grid (its first row removed).
    let row_end = rows_at + base[rows_at..].find("],").unwrap() + 2;
    let mut short = base.clone();
    short.replace_range(rows_at..row_end, "");
    assert!(refusal(&short).contains("is not a histogram over the bins and lags"));
    // Not a sparse row: a bin past the last, or listed twice.
    let mut beyond = base.clone();
    beyond.replace_range(first_pair..comma, "90");
    assert!(refusal(&beyond).contains("beyond the last bin"));
}
