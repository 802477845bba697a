//! `meander slurm ...` as a user runs it, against fake SLURM programs put first on
//! PATH (`scontrol`, `sbatch`, `squeue`, written by this test): the `--dry-run` script
//! against a golden file, MaxArraySize splitting, the job ids recorded in the campaign
//! database and shown by `meander status`, and the clear errors.
//!
//! After an intended change of the script, regenerate the golden files with
//! `UPDATE_GOLDEN=1 cargo test --release -p tests --test slurm_cli` and review the
//! diff.

use std::path::{Path, PathBuf};
use std::process::Command;
use support::{Scratch, meander_command};

const SPEC: &str = r#"
name = "slurm-cli"
rule = "wall-follow"
time = 10.0
box = "infinite"
[grid]
density = [0.1, 0.2]
radius = [1.0]
seeds = 2
[run]
tracers_per_task = 1
"#;

struct Env {
    root: Scratch,
    dir: PathBuf,
    fake_bin: PathBuf,
}

impl Env {
    fn new(tag: &str) -> Env {
        let root = Scratch::with_spec(tag, SPEC);
        let fake_bin = root.join("fake-bin");
        std::fs::create_dir_all(&fake_bin).expect("fake bin");
        let env = Env { dir: root.join("campaign"), fake_bin, root };
        env.fake("scontrol", &format!(
            "#!/bin/bash\nif [ \"$1 $2\" = \"show config\" ]; then\n  echo 'Configuration data as of 2026-01-01T00:00:00'\n  echo 'MaxArraySize            = '\"$(< {}/max-array)\"\n  echo 'MaxJobCount             = 10000'\n  exit 0\nfi\nexit 1\n",
            env.root.display()
        ));
        std::fs::write(env.root.join("max-array"), "1001").expect("max");
        // sbatch: keeps each script, answers 500, 501, ...
        env.fake("sbatch", &format!(
            "#!/bin/bash\nR={}\n[ \"$1\" = --parsable ] || exit 2\nn=$(ls \"$R\"/submitted-*.sh 2>/dev/null | wc -l)\ncat > \"$R/submitted-$n.sh\"\necho $((500 + n))\n",
            env.root.display()
        ));
        // squeue: the canned lines of R/queue whose job id is asked for.
        env.fake(
            "squeue",
            &format!(
                "#!/bin/bash\nfor a in \"$@\"; do case \"$a\" in --jobs=*) ids=\"${{a#--jobs=}}\";; esac; done\n\
             touch {r}/queue\nfor id in ${{ids//,/ }}; do grep \"^${{id}}[_|]\" {r}/queue || true; done\n",
                r = env.root.display()
            ),
        );
        env
    }

    fn fake(&self, name: &str, body: &str) {
        use std::os::unix::fs::PermissionsExt;
        let p = self.fake_bin.join(name);
        std::fs::write(&p, body).expect("fake program");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    }

    /// `meander` with the fake SLURM programs first on PATH.
    fn command(&self) -> Command {
        let path = format!("{}:{}", self.fake_bin.display(), std::env::var("PATH").unwrap_or_default());
        let mut c = meander_command();
        c.env("PATH", path);
        c
    }

    fn meander(&self, args: &[&str]) -> (i32, String, String) {
        support::output_of(self.command().args(args))
    }

    /// Runs `meander` with the words of `line`, `@D` standing for the campaign folder.
    fn words(&self, line: &str) -> (i32, String, String) {
        let args: Vec<String> = line.split_whitespace().map(|w| w.replace("@D", self.d())).collect();
        self.meander(&args.iter().map(String::as_str).collect::<Vec<_>>())
    }

    /// A fresh scratch folder with the campaign initialised.
    fn with_campaign(tag: &str) -> Env {
        let env = Env::new(tag);
        env.init();
        env
    }

    fn init(&self) {
        support::init_from(&self.root.join("spec.toml"), &self.dir);
    }

    /// The (queued, running) task counts that `meander slurm autoscale --dir dir`
    /// logs at its first look (then it is stopped); panics with its log if that look
    /// failed or it ended first.
    fn autoscale_look(&self, dir: &str) -> (u64, u64) {
        use std::io::{BufRead, BufReader};
        let args = ["slurm", "autoscale", "--dir", dir, "--workers", "2", "--walltime", "00:30:00"];
        let mut child = self
            .command()
            .args(args)
            .args(["--cpus-per-task", "1", "--worker", "/bin/true"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn autoscale");
        let mut log = BufReader::new(child.stderr.take().expect("stderr"));
        let mut seen = String::new();
        // Its first line is the look's: "N queued, M running tasks; ..." or an error.
        let counts = loop {
            let mut line = String::new();
            if log.read_line(&mut line).expect("autoscale log") == 0 {
                break None;
            }
            seen.push_str(&line);
            if let Some((_, rest)) = line.split_once(" slurm autoscale: ") {
                let w: Vec<&str> = rest.split_whitespace().collect();
                break match (w.first(), w.get(1), w.get(2), w.get(3)) {
                    (Some(q), Some(&"queued,"), Some(r), Some(&"running")) => q.parse().ok().zip(r.parse().ok()),
                    _ => None,
                };
            }
        };
        let _ = child.kill();
        let _ = child.wait();
        counts.unwrap_or_else(|| panic!("autoscale logged no counts: {seen}"))
    }

    fn d(&self) -> &str {
        self.dir.to_str().expect("utf-8 path")
    }

    fn submitted(&self) -> Vec<String> {
        (0..)
            .map(|i| self.root.join(format!("submitted-{i}.sh")))
            .take_while(|p| p.exists())
            .map(|p| std::fs::read_to_string(p).expect("script"))
            .collect()
    }
}

/// Replaces this run's absolute paths with placeholders.
fn normalise(script: &str, dir: &Path) -> String {
    let bin = support::bin("meander");
    let bin = bin.canonicalize().unwrap_or(bin);
    let bin_dir = bin.parent().expect("bin dir").to_str().expect("utf-8").to_owned();
    let dir = dir.canonicalize().expect("campaign dir");
    script.replace(dir.to_str().expect("utf-8"), "@CAMPAIGN@").replace(&bin_dir, "@BIN@")
}

/// Checks `actual` against `golden/<name>` of this crate.
fn check_golden(name: &str, actual: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden").join(name);
    support::check_golden(&path, actual, "UPDATE_GOLDEN=1 cargo test --release -p tests --test slurm_cli");
}

#[test]
fn dry_run_prints_the_golden_script_and_submits_nothing() {
    let env = Env::with_campaign("golden");
    let (code, out, err) = env.words("slurm submit --dir @D --jobs 8 --throttle 4 --time 02:00:00 --cpus-per-task 4 --partition compute --account proj-42 --mem 2G --signal-lead 240 --dry-run -- --qos=long --constraint avx2");
    assert_eq!(code, 0, "{err}");
    check_golden("slurm-submit-dry-run.sbatch", &normalise(&out, &env.dir));
    assert!(env.submitted().is_empty(), "a dry run submitted something");
    assert!(!env.dir.join("slurm-logs").exists());
}

#[test]
fn coordinator_dry_run_prints_the_golden_script() {
    let env = Env::with_campaign("coord-golden");
    let (code, out, err) =
        env.words("slurm coordinator --dir @D --time 3-00:00:00 --partition long --port 8765 --dry-run");
    assert_eq!(code, 0, "{err}");
    check_golden("slurm-coordinator-dry-run.sbatch", &normalise(&out, &env.dir));
    assert!(env.submitted().is_empty());
}

#[test]
fn dry_run_splits_over_max_array_size() {
    let env = Env::with_campaign("dry-split");
    std::fs::write(env.root.join("max-array"), "3").expect("max");
    let (code, out, err) =
        env.words("slurm submit --dir @D --jobs 7 --time 10:00 --cpus-per-task 1 --signal-lead 60 --dry-run");
    assert_eq!(code, 0, "{err}");
    let arrays: Vec<&str> = out.lines().filter(|l| l.starts_with("#SBATCH --array=")).collect();
    assert_eq!(arrays, ["#SBATCH --array=0-2", "#SBATCH --array=0-2", "#SBATCH --array=0-0"]);
    assert_eq!(out.matches("#!/bin/bash").count(), 3);
    assert!(out.contains("# ---- submission 3 of 3: 1 workers ----"), "{out}");
}

#[test]
fn submit_splits_records_and_status_shows_the_jobs() {
    let env = Env::with_campaign("submit");
    std::fs::write(env.root.join("max-array"), "2").expect("max");
    // A coordinator job that is running but has not served yet: the URL file is still
    // an earlier coordinator's. The workers are submitted (they follow the file), with
    // a line saying so.
    std::fs::write(env.dir.join("coordinator.url"), "http://127.0.0.1:9\n").expect("url");
    let (code, out, err) = env.words("slurm coordinator --dir @D --time 01:00:00");
    assert_eq!((code, out.as_str()), (0, "500\n"), "{err}");
    std::fs::write(env.root.join("queue"), "500|RUNNING|None\n").expect("queue");
    let (code, out, err) =
        env.words("slurm submit --dir @D --jobs 5 --time 00:30:00 --cpus-per-task 2 --worker /bin/true");
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("coordinator job 500 is RUNNING and has not served yet"), "{err}");
    assert_eq!(out, "501\n502\n503\n", "the job ids, one a line");
    let scripts: Vec<String> = env.submitted().into_iter().skip(1).collect();
    let arrays: Vec<&str> =
        scripts.iter().flat_map(|s| s.lines().filter(|l| l.starts_with("#SBATCH --array="))).collect();
    assert_eq!(arrays, ["#SBATCH --array=0-1", "#SBATCH --array=0-1", "#SBATCH --array=0-0"]);
    assert!(scripts.iter().all(|s| s.contains("WORKER=/bin/true\n")));
    assert!(env.dir.join("slurm-logs").is_dir(), "sbatch does not create the log folder: meander must");

    std::fs::write(
        env.root.join("queue"),
        "500|RUNNING|None\n501_0|COMPLETED|None\n501_1|RUNNING|None\n502_[0-1]|PENDING|JobArrayTaskLimit\n",
    )
    .expect("queue");
    let (code, out, err) = env.meander(&["status", "--dir", env.d(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("status JSON");
    assert_eq!(v["schema"], "meander.status/1");
    assert_eq!(v["tasks"]["queued"], 4);
    let jobs: Vec<(String, String)> = v["slurm_jobs"]
        .as_array()
        .expect("slurm_jobs")
        .iter()
        .map(|j| (j["job_id"].as_str().unwrap_or("").to_owned(), j["state"].as_str().unwrap_or("").to_owned()))
        .collect();
    let want =
        [("500", "RUNNING"), ("501_0", "COMPLETED"), ("501_1", "RUNNING"), ("502_[0-1]", "PENDING"), ("503", "ENDED")];
    assert_eq!(jobs, want.map(|(a, b)| (a.to_owned(), b.to_owned())));

    let (code, out, err) = env.meander(&["status", "--dir", env.d()]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("SLURM jobs: 1 COMPLETED, 1 ENDED, 1 PENDING, 2 RUNNING"), "{out}");
    assert!(out.contains("502_[0-1]"), "{out}");
}

#[test]
fn status_without_slurm_jobs_has_no_slurm_key() {
    let env = Env::with_campaign("nojobs");
    let (code, out, err) = env.meander(&["status", "--dir", env.d(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("status JSON");
    assert!(v.get("slurm_jobs").is_none(), "{out}");
    assert!(!out.contains("SLURM"));
}

#[test]
fn clear_errors() {
    let env = Env::new("errors");
    let args = |d: &str| {
        vec![
            "slurm".to_owned(),
            "submit".into(),
            "--dir".into(),
            d.to_owned(),
            "--jobs".into(),
            "1".into(),
            "--time".into(),
            "01:00:00".into(),
            "--cpus-per-task".into(),
            "1".into(),
            "--worker".into(),
            "/bin/true".into(),
        ]
    };
    let run = |a: &[String]| env.meander(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let (code, _, err) = run(&args(env.d()));
    assert_ne!(code, 0);
    assert!(err.contains("no campaign in") && err.contains("meander init"), "{err}");

    env.init();
    let (code, _, err) = run(&args(env.d()));
    assert_ne!(code, 0);
    assert!(err.contains("coordinator.url is missing"), "{err}");
    assert!(err.contains("`meander serve --dir") && err.contains("`meander slurm coordinator --dir"), "{err}");

    // A URL file left by a coordinator that stopped, and no coordinator job: refused
    // (the workers would retry a port nobody answers, and fail), with what to run.
    std::fs::write(env.dir.join("coordinator.url"), "http://127.0.0.1:9\n").expect("url");
    let (code, _, err) = run(&args(env.d()));
    assert_ne!(code, 0);
    assert!(err.contains("no coordinator answers at http://127.0.0.1:9"), "{err}");
    assert!(err.contains("no coordinator job of this campaign is queued or running"), "{err}");
    assert!(err.contains("meander slurm coordinator --dir") && err.contains("nothing was submitted"), "{err}");
    assert!(env.submitted().is_empty(), "a worker job was submitted");

    // A coordinator serves the campaign, but there is no sbatch. On a port of its own:
    // serve would reuse the URL file's port 9, which root can bind, and another test
    // of this file uses that URL as one nobody answers.
    let _server = support::Server::start(&env.dir, &["--bind", "127.0.0.1:0"]);
    std::fs::remove_file(env.fake_bin.join("sbatch")).expect("rm sbatch");
    let path_without_sbatch = format!("{}:/usr/bin/nonexistent", env.fake_bin.display());
    let out = meander_command().args(args(env.d())).env("PATH", path_without_sbatch).output().expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("sbatch not found: is SLURM installed and on PATH?"), "{err}");

    let mut bad = args(env.d());
    bad[7] = "1:75:00".into();
    let (code, _, err) = run(&bad);
    assert_eq!(code, 2);
    assert!(err.contains("minutes must be below 60"), "{err}");
}

/// While a coordinator serves the campaign, `meander slurm` records its jobs and
/// `meander status` / `results` read through the coordinator's API: shown by running
/// them on a second view of the folder whose `campaign.db` is garbage (as a login
/// node must treat a database another node writes over NFS), which any of them would
/// fail on had it opened the file. `meander slurm autoscale`'s task counts (`GET
/// /v1/task-counts`), through the coordinator and then from the database, are the
/// status document's totals with tasks in every state.
/// Long on purpose: one scenario on one serving coordinator, command by command.
#[test]
fn while_a_coordinator_serves_the_commands_go_through_it_not_the_database() {
    let env = Env::new("via-api");
    // 10 tasks, so that each state has its own count.
    std::fs::write(env.root.join("spec.toml"), SPEC.replace("seeds = 2", "seeds = 5")).expect("spec");
    env.init();
    let server = support::Server::start(&env.dir, &[]);
    let view = env.root.join("view");
    std::fs::create_dir_all(&view).expect("view");
    for f in ["coordinator.url", "token"] {
        std::fs::copy(env.dir.join(f), view.join(f)).expect("copy");
    }
    std::fs::write(view.join("campaign.db"), "not a database: do not open").expect("garbage db");
    let v = view.to_str().expect("utf-8");
    // Tasks in every state: 3 done, 1 failed (max_attempts = 3 failures; a failed
    // attempt puts the task back first in the queue), 2 leased, 4 queued.
    for _ in 0..3 {
        let done = server.lease();
        let r = server.post_json("/v1/report", &support::report(&done, 1, 1e9, true));
        assert_eq!(r.status, 200, "{}", r.body);
    }
    for _ in 0..3 {
        let l = server.lease();
        let body = format!(r#"{{"lease_id":"{}","task_id":{},"reason":"boom"}}"#, l.lease_id, l.task.task_id);
        assert_eq!(server.post("/v1/fail", body.as_bytes()).status, 200);
    }
    let _running = [server.lease(), server.lease()];

    let (code, out, err) = env.meander(&[
        "slurm",
        "submit",
        "--dir",
        v,
        "--jobs",
        "3",
        "--time",
        "00:30:00",
        "--cpus-per-task",
        "1",
        "--worker",
        "/bin/true",
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(out, "500\n");
    let (code, out, err) = env.meander(&["slurm", "coordinator", "--dir", v, "--time", "01:00:00"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(out, "501\n");

    std::fs::write(env.root.join("queue"), "500_[0-2]|PENDING|Priority\n").expect("queue");
    let (code, out, err) = env.meander(&["status", "--dir", v, "--json"]);
    assert_eq!(code, 0, "{err}");
    let st: serde_json::Value = serde_json::from_str(&out).expect("status JSON");
    let mixed = serde_json::json!({"queued": 4, "running": 2, "done": 3, "failed": 1});
    assert_eq!(st["tasks"], mixed, "{out}");
    let jobs: Vec<(String, String, String)> = st["slurm_jobs"]
        .as_array()
        .expect("slurm_jobs")
        .iter()
        .map(|j| {
            let s = |k: &str| j[k].as_str().unwrap_or("").to_owned();
            (s("job_id"), s("state"), s("kind"))
        })
        .collect();
    let want = [("500_[0-2]", "PENDING", "worker"), ("501", "ENDED", "coordinator")];
    assert_eq!(jobs, want.map(|(a, b, c)| (a.to_owned(), b.to_owned(), c.to_owned())));
    let (code, via_api, err) = env.meander(&["results", "--dir", v, "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    // The route refuses what is not a job record, and anyone without the token.
    let job = |kind: &str| {
        format!(
            r#"{{"job_id":9,"kind":"{kind}","array_size":1,"submitted_by":"t","time_limit":"1:00","cluster":null,"script":""}}"#
        )
    };
    let r = server.post("/v1/slurm-jobs", job("evil").as_bytes());
    assert_eq!(r.status, 400, "{}", r.body);
    let why: serde_json::Value = serde_json::from_str(&r.body).expect("error JSON");
    assert_eq!(why["error"], r#"kind "evil": must be "worker" or "coordinator""#);
    assert_eq!(server.post("/v1/slurm-jobs", b"{\"job_id\":").status, 400);
    // An empty array breaks a CHECK of the table: refused before any write.
    let empty = job("worker").replace("\"array_size\":1", "\"array_size\":0");
    let r = server.post("/v1/slurm-jobs", empty.as_bytes());
    assert_eq!(r.status, 400, "{}", r.body);
    let r = support::http(&server.addr, "POST", "/v1/slurm-jobs", None, job("worker").as_bytes());
    assert_eq!(r.status, 401, "{}", r.body);
    assert_eq!(support::http(&server.addr, "GET", "/v1/slurm-jobs", Some("wrong"), b"").status, 401);

    // The counts alone are the status document's totals: from the route, and as
    // `meander slurm autoscale` reads them (through the coordinator: the view's
    // database is garbage). It finds the 3 pending elements enough (at most 2 wanted)
    // and submits nothing.
    let r = server.get("/v1/task-counts");
    assert_eq!(r.status, 200, "{}", r.body);
    let counts: serde_json::Value = serde_json::from_str(&r.body).expect("counts JSON");
    assert_eq!(counts, st["tasks"]);
    assert_eq!(env.autoscale_look(v), (4, 2));
    assert_eq!(env.submitted().len(), 2, "autoscale submitted a job");
    for token in [None, Some("wrong")] {
        let r = support::http(&server.addr, "GET", "/v1/task-counts", token, b"");
        assert_eq!(r.status, 401, "{}", r.body);
        assert!(r.body.contains("bearer token"), "{}", r.body);
    }

    // The coordinator wrote the jobs into the real database; with it stopped, the
    // commands read that database directly and agree with what it served.
    drop(server);
    std::fs::remove_file(env.dir.join("coordinator.url")).expect("rm url");
    let (code, direct, err) = env.meander(&["results", "--dir", env.d(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(via_api, direct, "results through the API and from the database");
    let (code, out, err) = env.meander(&["status", "--dir", env.d(), "--json"]);
    assert_eq!(code, 0, "{err}");
    let direct: serde_json::Value = serde_json::from_str(&out).expect("status JSON");
    assert_eq!(direct["slurm_jobs"], st["slurm_jobs"], "recorded by the coordinator");
    assert_eq!(direct["points"], st["points"]);
    assert_eq!(direct["tasks"], mixed);
    assert_eq!(env.autoscale_look(env.d()), (4, 2), "the counts read from the database");
    assert_eq!(env.submitted().len(), 2, "autoscale submitted a job");
    // Without a coordinator the garbage view is read as a database, and refused.
    let (code, _, err) = env.meander(&["status", "--dir", v, "--json"]);
    assert_ne!(code, 0, "a garbage database is an error: {err}");
}
