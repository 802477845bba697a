//! The campaign farm with real processes and a real SQLite file: `meander init`,
//! `meander serve` under abuse and SIGKILL, `meander status` / `results`.

use schemas::{CAMPAIGN_HEADER, HeartbeatRequest, LeaseResponse, ReleaseRequest, ReportRequest, ReportResponse};
use std::path::Path;
use std::time::{Duration, Instant};
use support::*;

#[test]
fn commands_refuse_a_folder_without_a_campaign_and_leave_it_untouched() {
    // Before, status and results said "cannot open D/coordinator.lock" for a missing
    // folder and left an empty lock file in a folder without a campaign.
    let dir = scratch("nocampaign");
    let empty = dir.join("empty");
    std::fs::create_dir(&empty).unwrap();
    let file = write(&dir.join("a-file"), "");
    let missing = dir.join("missing").to_str().unwrap().to_string();
    for folder in [empty.to_str().unwrap(), file.as_str(), missing.as_str()] {
        for cmd in ["status", "results"] {
            let (code, out, err) = meander(&[cmd, "--dir", folder]);
            assert_ne!(code, 0, "{cmd} {folder}");
            assert!(out.is_empty());
            assert_eq!(err.trim().lines().count(), 1, "{cmd} {folder}: {err}");
            assert!(err.contains("no campaign in") && err.contains("meander init"), "{cmd} {folder}: {err}");
        }
    }
    assert_eq!(std::fs::read_dir(&empty).unwrap().count(), 0, "something was created in a folder without a campaign");
    assert!(!Path::new(&missing).exists());
}

#[test]
fn two_inits_racing_on_a_new_folder_create_one_campaign() {
    // Both build their database in scratch folders at once (~0.5 s each for 160,000
    // tasks); before, each then moved its own into place and said "created", the later
    // replacing the database (and spec copy, and token) under the earlier's coordinator.
    let dir = scratch("initrace");
    // The scratch folder of an init killed while it built (its pid is gone).
    let gone = std::process::Command::new("true").spawn().unwrap();
    let gone_pid = gone.id();
    let _ = { gone }.wait();
    let abandoned = dir.join(format!(".camp.init-{gone_pid}"));
    std::fs::create_dir(&abandoned).unwrap();
    write(&abandoned.join("campaign.db"), "half built");
    let big = SPEC.replace("seeds   = 2", "seeds   = 40000");
    let specs = [write(&dir.join("a.toml"), &big), write(&dir.join("b.toml"), &big.replace("time = 50", "time = 60"))];
    let spawned: Vec<_> = specs
        .iter()
        .map(|s| {
            meander_command()
                .args(["init", s, "--dir", dir.join("camp").to_str().unwrap()])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let outcomes: Vec<_> = spawned.into_iter().map(|c| c.wait_with_output().unwrap()).collect();
    let created: Vec<usize> = (0..2).filter(|&i| outcomes[i].status.success()).collect();
    let said = |i: usize| {
        format!("{}{}", String::from_utf8_lossy(&outcomes[i].stdout), String::from_utf8_lossy(&outcomes[i].stderr))
    };
    assert_eq!(created.len(), 1, "exactly one init may create the campaign: {} / {}", said(0), said(1));
    let (winner, loser) = (created[0], 1 - created[0]);
    assert!(said(winner).contains("created campaign"), "{}", said(winner));
    assert!(said(loser).contains("another spec"), "the later init must be refused: {}", said(loser));
    let camp2 = dir.join("camp");
    assert_eq!(integrity(&camp2), "ok");
    let copy = std::fs::read_to_string(camp2.join("campaign.toml")).unwrap();
    let time = if winner == 0 { "time = 50" } else { "time = 60" };
    assert!(copy.contains(time), "the spec copy is not the winner's: {copy}");
    let st = status_json(&camp2);
    assert_eq!(st["tasks"]["queued"].as_u64(), Some(160_000), "{st}");
    // No scratch folder is left behind, nor the abandoned one.
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name()).collect();
    assert!(left.iter().all(|n| !n.to_string_lossy().contains(".init-")), "{left:?}");
}

#[test]
fn an_empty_damaged_or_foreign_database_is_refused_with_advice_and_left_alone() {
    // Before, retry and serve migrated an empty campaign.db into an empty campaign
    // (status then showed "0 tasks"), and a damaged one was met with advice to run
    // `meander init`, which refused it. Later, serve, init, retry and run refused
    // them but had already switched the file to WAL as they connected: another
    // program's database got a rewritten header and -wal/-shm files, an empty file
    // became a 4 kB database.
    let dir = scratch("baddb");
    let good = init(&dir, SPEC);
    let spec = dir.join("spec.toml");
    let spec = spec.to_str().unwrap();
    let empty = dir.join("empty");
    std::fs::create_dir(&empty).unwrap();
    write(&empty.join("campaign.db"), "");
    let damaged = dir.join("damaged");
    std::fs::create_dir(&damaged).unwrap();
    let bytes = std::fs::read(good.join("campaign.db")).unwrap();
    std::fs::write(damaged.join("campaign.db"), &bytes[..100]).unwrap();
    let foreign = dir.join("foreign");
    std::fs::create_dir(&foreign).unwrap();
    foreign_sqlite_database(&foreign.join("campaign.db"));
    // Campaign folders whose database was replaced: their token is still there.
    for camp in [&empty, &damaged, &foreign] {
        std::fs::copy(good.join("token"), camp.join("token")).unwrap();
    }
    for (camp, why) in
        [(&empty, "none of a campaign's tables"), (&damaged, "malformed"), (&foreign, "none of a campaign's tables")]
    {
        let c = camp.to_str().unwrap();
        let before = std::fs::read(camp.join("campaign.db")).unwrap();
        for args in [
            vec!["status", "--dir", c],
            vec!["results", "--dir", c],
            vec!["retry", "--dir", c],
            vec!["serve", "--dir", c],
            vec!["init", spec, "--dir", c],
            vec!["run", spec, "--dir", c, "--workers", "1"],
            vec!["slurm", "submit", "--dir", c, "--jobs", "1", "--time", "10", "--cpus-per-task", "1", "--dry-run"],
            vec!["slurm", "coordinator", "--dir", c, "--time", "10", "--dry-run"],
        ] {
            let (code, _, err) = meander(&args);
            assert_eq!(code, 1, "{args:?} accepted it, or called it a usage error: {err}");
            assert!(err.contains("not a usable campaign database") && err.contains(why), "{args:?}: {err}");
            assert!(err.contains("backup") && err.contains("move it aside"), "{args:?}: {err}");
            assert_eq!(err.matches(why).count(), 1, "the reason is said once: {err}");
            assert_eq!(std::fs::read(camp.join("campaign.db")).unwrap(), before, "{args:?} changed the file");
            // (The damaged file is a WAL database's first page: SQLite itself makes
            // its -wal and -shm files to read it.)
            if camp != &damaged {
                let mut left: Vec<_> = std::fs::read_dir(camp)
                    .unwrap()
                    .flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect();
                left.retain(|n| n.starts_with("campaign.db"));
                assert_eq!(left, ["campaign.db"], "{args:?} left files beside it");
            }
        }
    }
    // A plain command's refusal is its one line.
    let (_, _, err) = meander(&["status", "--dir", empty.to_str().unwrap()]);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// Another program's SQLite database (rollback journal, one table of its own).
fn foreign_sqlite_database(path: &Path) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        use sqlx::{ConnectOptions, Connection};
        let mut c = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(sqlx::sqlite::SqliteJournalMode::Delete)
            .connect()
            .await
            .unwrap();
        sqlx::query("CREATE TABLE readings (t REAL, v REAL)").execute(&mut c).await.unwrap();
        sqlx::query("INSERT INTO readings VALUES (1.0, 2.0)").execute(&mut c).await.unwrap();
        c.close().await.unwrap();
    });
}

/// `source` bind-mounted read-only at `target`; false (after cleaning up) if the
/// mount cannot be made, which only a non-root user may accept.
fn read_only_mount(source: &Path, target: &Path) -> bool {
    let run =
        |args: &[&std::ffi::OsStr]| std::process::Command::new("mount").args(args).status().is_ok_and(|s| s.success());
    std::fs::create_dir(target).unwrap();
    let mounted = run(&["--bind".as_ref(), source.as_os_str(), target.as_os_str()])
        && run(&["-o".as_ref(), "remount,bind,ro".as_ref(), target.as_os_str()]);
    if !mounted {
        let _ = std::process::Command::new("umount").arg(target).status();
        assert!(unsafe { libc::geteuid() } != 0, "root could not make a read-only bind mount");
        eprintln!("skipped: a read-only bind mount needs root");
    }
    mounted
}

#[test]
fn a_finished_campaign_on_a_read_only_mount_can_be_read() {
    // No -shm file and a folder that cannot be written: SQLite cannot read the WAL
    // database read-only or read-write; it is read as immutable. Needs root (mount).
    let dir = scratch("romount");
    let camp = init(&dir, SPEC);
    for f in ["campaign.db-shm", "campaign.db-wal", "coordinator.lock"] {
        let _ = std::fs::remove_file(camp.join(f));
    }
    // A copy of a campaign whose coordinator was SIGKILLed after a lease: its WAL
    // holds that commit, which an immutable read would silently leave out.
    let killed = dir.join("killed");
    std::fs::create_dir(&killed).unwrap();
    {
        let mut server = Server::start(&camp, &[]);
        server.lease();
        server.kill9();
    }
    for f in ["campaign.db", "campaign.db-wal", "token"] {
        std::fs::copy(camp.join(f), killed.join(f)).unwrap();
    }
    for f in ["campaign.db-shm", "campaign.db-wal", "coordinator.lock", "coordinator.url", "coordinator.pid"] {
        let _ = std::fs::remove_file(camp.join(f));
    }
    assert!(std::fs::metadata(killed.join("campaign.db-wal")).unwrap().len() > 0, "the WAL should hold the lease");
    let (ro, ro_killed) = (dir.join("ro"), dir.join("ro-killed"));
    if !read_only_mount(&camp, &ro) {
        return;
    }
    let (code, out, err) = meander(&["status", "--dir", ro.to_str().unwrap()]);
    let _ = std::process::Command::new("umount").arg(&ro).status();
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("8 tasks"), "{out}");
    if !read_only_mount(&killed, &ro_killed) {
        return;
    }
    let (code, _, err) = meander(&["status", "--dir", ro_killed.to_str().unwrap()]);
    let _ = std::process::Command::new("umount").arg(&ro_killed).status();
    assert_ne!(code, 0, "the WAL's commits would be missing from what was read");
    assert!(err.contains("never checkpointed") && err.contains("copy the folder somewhere writable"), "{err}");
}

#[test]
fn init_is_atomic_idempotent_and_only_extends() {
    let dir = scratch("init");
    let camp = dir.join("camp");
    let c = camp.to_str().unwrap();

    // A bad spec: field and reason, nothing created.
    let bad = write(&dir.join("bad.toml"), &SPEC.replace("time = 50", "time = -5"));
    let (code, _, err) = meander(&["init", &bad, "--dir", c]);
    assert_ne!(code, 0);
    assert!(err.contains("`time`") && err.contains("positive"), "{err}");
    assert!(!camp.exists(), "a refused spec must create nothing");
    let unknown = write(&dir.join("unknown.toml"), &SPEC.replace("[run]", "[run]\ncolour = 1"));
    let (code, _, err) = meander(&["init", &unknown, "--dir", c]);
    assert_ne!(code, 0);
    assert!(err.contains("run.colour") && err.contains("unknown field"), "{err}");
    assert!(!camp.exists());

    let camp = init(&dir, SPEC);
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(camp.join("token")).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600);
    assert_eq!(std::fs::read_to_string(camp.join("token")).unwrap().trim().len(), 64);
    assert!(camp.join("campaign.toml").exists());
    // The database holds exactly the enumeration of the schemas crate.
    let spec = schemas::CampaignSpec::from_toml(SPEC).unwrap();
    let want: Vec<(i64, i64, i64)> = schemas::enumerate_tasks(&spec)
        .iter()
        .map(|t| (t.task_id as i64, t.point as i64, t.seed_index as i64))
        .collect();
    assert_eq!(task_keys(&camp), want);
    let s = status_json(&camp);
    assert_eq!(s["schema"], "meander.status/1");
    assert_eq!(s["tasks"]["queued"], 8);
    assert_eq!(s["points"].as_array().unwrap().len(), 4);
    // Sorted by (radius, density), inf as a string.
    let order: Vec<(String, f64)> = s["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["radius"].to_string(), p["density"].as_f64().unwrap()))
        .collect();
    assert_eq!(order, vec![("1.0".into(), 0.1), ("1.0".into(), 0.3), ("\"inf\"".into(), 0.1), ("\"inf\"".into(), 0.3)]);

    // Same spec: a no-op.
    let spec = dir.join("spec.toml");
    let (code, out, _) = meander(&["init", spec.to_str().unwrap(), "--dir", c]);
    assert_eq!(code, 0);
    assert!(out.contains("nothing to do"), "{out}");

    // A changed spec: refused with what differs.
    let longer = write(&dir.join("longer.toml"), &SPEC.replace("time = 50", "time = 80"));
    let (code, _, err) = meander(&["init", &longer, "--dir", c]);
    assert_ne!(code, 0);
    assert!(err.contains("time: 50 -> 80") && err.contains("--extend"), "{err}");
    let (code, _, err) = meander(&["init", &longer, "--dir", c, "--extend"]);
    assert_ne!(code, 0);
    assert!(err.contains("would change the results"), "{err}");

    // More seeds and a new point: extended, nothing else touched.
    let more = write(
        &dir.join("more.toml"),
        &SPEC.replace("seeds   = 2", "seeds = 3").replace("[0.1, 0.3]", "[0.1, 0.3, 0.5]"),
    );
    let (code, _, err) = meander(&["init", &more, "--dir", c]);
    assert_ne!(code, 0, "{err}");
    let (code, out, err) = meander(&["init", &more, "--dir", c, "--extend"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("10 new tasks, 2 new grid points"), "{out}");
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["queued"], 18);
    let (code, out, _) = meander(&["init", &more, "--dir", c, "--extend"]);
    assert_eq!(code, 0);
    assert!(out.contains("nothing to do"), "{out}");
    // Removing a point is not an extension.
    let (code, _, err) = meander(&["init", spec.to_str().unwrap(), "--dir", c, "--extend"]);
    assert_ne!(code, 0);
    assert!(err.contains("cannot remove"), "{err}");
    assert_eq!(integrity(&camp), "ok");
}

#[test]
fn extending_a_campaign_whose_log_axis_densities_are_stored_a_bit_off_adds_no_points() {
    // A campaign made by a build that took log-axis densities from the C library's
    // exp and ln (whose last bit depends on the CPU) holds them up to 2 units in the
    // last place off what this build computes. Extending it by a seed must add tasks
    // at its own points, not a near-twin of each.
    let dir = scratch("extend-log");
    let text = SPEC.replace("[0.1, 0.3]", r#"{ from = 0.02, to = 0.35, steps = 5, scale = "log" }"#);
    let camp = init(&dir, &text);
    let c = camp.to_str().unwrap();
    let before = status_json(&camp)["points"].as_array().unwrap().len();
    assert_eq!(before, 10);
    // Nudge every stored density: +1, -2, +2, ... units in the last place.
    let nudge = r#"
import sqlite3, struct, sys
db = sqlite3.connect(sys.argv[1])
for (i, d) in db.execute("SELECT point_id, density FROM points").fetchall():
    bits = struct.unpack("<q", struct.pack("<d", d))[0] + [1, -2, 2][i % 3]
    db.execute("UPDATE points SET density = ? WHERE point_id = ?", (struct.unpack("<d", struct.pack("<q", bits))[0], i))
db.commit()
print(db.execute("SELECT COUNT(*) FROM points").fetchone()[0])
"#;
    let out =
        std::process::Command::new("python3").arg("-c").arg(nudge).arg(camp.join("campaign.db")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let more = write(&dir.join("more.toml"), &text.replace("seeds   = 2", "seeds = 3"));
    let (code, out, err) = meander(&["init", &more, "--dir", c, "--extend"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("10 new tasks, 0 new grid points"), "{out}");
    let s = status_json(&camp);
    assert_eq!(s["points"].as_array().unwrap().len(), before);
    assert_eq!(s["tasks"]["queued"], 30);
    assert_eq!(integrity(&camp), "ok");
}

#[test]
fn init_a_million_tasks() {
    let dir = scratch("million");
    let spec = SPEC
        .replace("[0.1, 0.3]", "{ from = 0.01, to = 0.4, steps = 1000 }")
        .replace("[1.0, \"inf\"]", "[0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, \"inf\"]")
        .replace("seeds   = 2", "seeds = 100");
    let t0 = Instant::now();
    let camp = init(&dir, &spec);
    let init_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let server = Server::start(&camp, &[]);
    let serve_s = t1.elapsed().as_secs_f64();
    let lease = server.lease();
    // Round robin: the first tasks are seed 0 of every point.
    assert_eq!(lease.task.seed_index, 0);
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["queued"], 999_999);
    eprintln!(
        "FARM init of 1000000 tasks: {init_s:.2} s (wall, including process start); serve start-up: {serve_s:.2} s"
    );
}

#[test]
fn api_abuse_gets_4xx_and_changes_nothing() {
    let dir = scratch("abuse");
    let camp = init(&dir, SPEC);
    // Leases of 3 s: the lease below must outlive the calls and `meander status` runs
    // between its reports on a loaded machine (1 s did not leave enough room).
    let server = Server::start(&camp, &["--lease-timeout", "3s", "--heartbeat", "1s"]);

    // No token / wrong token.
    let r = http(&server.addr, "POST", "/v1/lease", None, br#"{"worker":"w","threads":1}"#);
    assert_eq!(r.status, 401, "{}", r.body);
    let r = http(&server.addr, "POST", "/v1/lease", Some("wrong"), br#"{"worker":"w","threads":1}"#);
    assert_eq!(r.status, 401);
    assert!(r.body.contains("\"error\""), "{}", r.body);
    // Health needs none.
    assert_eq!(http(&server.addr, "GET", "/health", None, b"").status, 200);
    // Garbage, wrong shape, unknown field, unknown route, oversized.
    assert_eq!(server.post("/v1/lease", b"\x00\xffgarbage").status, 400);
    assert_eq!(server.post("/v1/lease", br#"{"worker":1}"#).status, 400);
    assert_eq!(server.post("/v1/lease", br#"{"worker":"w","threads":1,"x":2}"#).status, 400);
    assert_eq!(server.post("/v1/nope", b"{}").status, 404);
    let big = vec![b' '; 33 * 1024 * 1024];
    assert_eq!(server.post("/v1/report", &big).status, 413);

    // A lease and its first report.
    let lease = server.lease();
    let r1 = report(&lease, 1, 10.0, false);
    let r = server.post_json("/v1/report", &r1);
    assert_eq!(r.status, 200, "{}", r.body);
    let ack: ReportResponse = serde_json::from_str(&r.body).unwrap();
    assert!(ack.accepted);
    let time_1 = r1.snapshot.simulated_time;
    assert!(time_1 > 0.0);
    // Replayed (its answer lost): accepted again, and not counted twice. The same
    // seq with another time is refused.
    let r = server.post_json("/v1/report", &r1);
    assert_eq!(r.status, 200, "{}", r.body);
    let other_time = report(&lease, 1, 12.0, false);
    let r = server.post_json("/v1/report", &other_time);
    assert_eq!(r.status, 409, "{}", r.body);
    assert!(r.body.contains("does not advance"), "{}", r.body);
    let total = |s: &serde_json::Value| -> f64 {
        s["points"].as_array().unwrap().iter().map(|p| p["simulated_time"].as_f64().unwrap()).sum()
    };
    assert_eq!(total(&status_json(&camp)), time_1);

    // A truncated checkpoint: 400.
    let mut r2 = report(&lease, 2, 20.0, false);
    let whole = r2.checkpoint.clone();
    r2.checkpoint.truncate(whole.len() / 2);
    let r = server.post_json("/v1/report", &r2);
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body.contains("checkpoint does not parse"), "{}", r.body);
    // A snapshot that is not the checkpoint's: 400.
    r2.checkpoint = whole;
    let mut forged = r2.clone();
    forged.snapshot.events += 1;
    assert_eq!(server.post_json("/v1/report", &forged).status, 400);
    // done = true with unfinished tracers: 400.
    let mut early = r2.clone();
    early.done = true;
    assert_eq!(server.post_json("/v1/report", &early).status, 400);
    // The checkpoint of another task: 400.
    let mut other = r2.clone();
    other.checkpoint = other.checkpoint.replacen("\"task_id\":0", "\"task_id\":1", 1);
    assert_eq!(server.post_json("/v1/report", &other).status, 400);
    // A checkpoint whose last tracer sums its TA MSD over a shorter lag grid (merging
    // the tracers would fail): 400, and the coordinator is still there.
    let mut grid = r2.clone();
    let key = "\"ta\":{\"taus\":[";
    let at = grid.checkpoint.rfind(key).unwrap() + key.len();
    let comma = grid.checkpoint[at..].find(',').unwrap();
    grid.checkpoint.replace_range(at..at + comma + 1, "");
    let r = server.post_json("/v1/report", &grid);
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body.contains("lag grid"), "{}", r.body);
    // Damaged counts: a checkpoint whose first histogram counts one pair more at its
    // first lag than its sums do (400, damaged), and a snapshot whose counts are not
    // the checkpoint's (400).
    let mut counts = r2.clone();
    let key = "\"hist\":{\"bins_per_decade\":8,\"lags\":[[[";
    let at = counts.checkpoint.find(key).unwrap() + key.len();
    let comma = at + counts.checkpoint[at..].find(',').unwrap();
    let end = comma + counts.checkpoint[comma..].find(']').unwrap();
    let n: u64 = counts.checkpoint[comma + 1..end].parse().unwrap();
    counts.checkpoint.replace_range(comma + 1..end, &(n + 1).to_string());
    let r = server.post_json("/v1/report", &counts);
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body.contains("damaged") && r.body.contains("sampler.ea.hist"), "{}", r.body);
    let mut forged_counts = r2.clone();
    forged_counts.snapshot.ta.hist.as_mut().unwrap().add(0, 1.0);
    let r = server.post_json("/v1/report", &forged_counts);
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body.contains("does not match the checkpoint"), "{}", r.body);
    // A snapshot formatted otherwise (pretty-printed) but equal: accepted below; one
    // with the same numbers for another task: 400.
    let mut elsewhere = r2.clone();
    elsewhere.snapshot.task_id = 5;
    let r = server.post_json("/v1/report", &elsewhere);
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body.contains("the snapshot is for task 5"), "{}", r.body);
    let pretty = serde_json::to_string_pretty(&r2.snapshot).unwrap();
    let plain = serde_json::to_string(&r2.snapshot).unwrap();
    let body = serde_json::to_string(&r2).unwrap().replacen(&plain, &pretty, 1);
    assert!(body.contains(&pretty));
    let r = server.post("/v1/report", body.as_bytes());
    assert_eq!(r.status, 200, "{}", r.body);
    // Going back in time under a new seq: 409.
    let back = report(&lease, 3, 5.0, false);
    let r = server.post_json("/v1/report", &back);
    assert_eq!(r.status, 409, "{}", r.body);
    assert!(r.body.contains("backwards"), "{}", r.body);

    // Release: the next lease gets the same task and its checkpoint verbatim.
    let rel = ReleaseRequest { lease_id: lease.lease_id.clone(), task_id: 0, checkpoint: None, seq: 2 };
    assert_eq!(server.post_json("/v1/release", &rel).status, 200);
    // Its replay is answered as the first copy was; another seq is refused.
    assert_eq!(server.post_json("/v1/release", &rel).status, 200);
    let rel3 = ReleaseRequest { seq: 3, ..rel.clone() };
    assert_eq!(server.post_json("/v1/release", &rel3).status, 409);
    let again = server.lease();
    assert_eq!(again.task.task_id, 0);
    assert_eq!(again.checkpoint.as_deref(), Some(r2.checkpoint.as_str()));
    // The old lease is stale now.
    assert_eq!(server.post_json("/v1/report", &report(&lease, 9, 30.0, false)).status, 409);

    // A lease left to expire: its report is refused, the task goes back to the queue.
    let idle = server.lease();
    let hb = HeartbeatRequest { lease_id: idle.lease_id.clone() };
    assert_eq!(server.post_json("/v1/heartbeat", &hb).status, 200);
    let keep = HeartbeatRequest { lease_id: again.lease_id.clone() };
    // Expired once the lease timeout has passed and the once-a-second expiry tick has
    // come: within 4 s of the heartbeat above.
    let deadline = Instant::now() + Duration::from_millis(5000);
    while Instant::now() < deadline {
        assert_eq!(server.post_json("/v1/heartbeat", &keep).status, 200);
        std::thread::sleep(Duration::from_millis(200));
    }
    let r = server.post_json("/v1/report", &report(&idle, 1, 10.0, false));
    assert_eq!(r.status, 409, "{}", r.body);
    assert_eq!(server.post_json("/v1/heartbeat", &hb).status, 409);
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["running"], 1, "{s}");

    // The kept lease finishes its task.
    let fin = report(&again, 1, 1e9, true);
    let r = server.post_json("/v1/report", &fin);
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(server.post_json("/v1/report", &fin).status, 200, "the replay of the completion");
    let mut fin2 = fin.clone();
    fin2.seq = 2;
    assert_eq!(server.post_json("/v1/report", &fin2).status, 409);
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["done"], 1);
    assert_eq!(total(&s), fin.snapshot.simulated_time);

    // Fail: attempts counted, failed after max_attempts (2).
    let f1 = server.lease();
    let body = format!(r#"{{"lease_id":"{}","task_id":{},"reason":"boom"}}"#, f1.lease_id, f1.task.task_id);
    assert_eq!(server.post("/v1/fail", body.as_bytes()).status, 200);
    // The expired task (1) had one attempt already; failing it once more marks it failed.
    assert_eq!(f1.task.task_id, 1);
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["failed"], 1, "{s}");

    // Still serving, and the database is sound.
    let r = server.get("/v1/status");
    assert_eq!(r.status, 200);
    assert_eq!(r.header(CAMPAIGN_HEADER), None);
    let lease_r = server.post("/v1/lease", br#"{"worker":"w","threads":1}"#);
    assert_eq!(lease_r.header(CAMPAIGN_HEADER).as_deref(), Some("pending"));
    assert_eq!(integrity(&camp), "ok");

    // Results: the done task counts once.
    let (code, out, err) = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    let res: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(res["schema"], "meander.results/2");
    let p = &res["points"][0];
    assert_eq!((p["density"].as_f64(), p["radius"].as_f64()), (Some(0.1), Some(1.0)));
    assert_eq!(p["tasks_done"], 1);
    assert_eq!(p["tracers"], 2);
    // Exactly the snapshot that was accepted, merged by sim-core's own code.
    let rows = |acc: &sim_core::MsdAccumulator| -> serde_json::Value {
        serde_json::from_str(&serde_json::to_string(&sim_core::observables::ensemble_rows(&[acc])).unwrap()).unwrap()
    };
    assert_eq!(p["ta"], rows(&fin.snapshot.ta));
    assert_eq!(p["ea"], rows(&fin.snapshot.ea));
    let (code, csv, _) = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "csv"]);
    assert_eq!(code, 0);
    assert!(csv.starts_with("density,radius,kind,t,count,msd,msd_err,alpha2"), "{csv}");
    // Its displacement histograms, every bin written out, add up to the rows' counts;
    // hist-csv has the same counts, one row per bin.
    let (ea, ta) = (fin.snapshot.ea.hist.as_ref(), fin.snapshot.ta.hist.as_ref());
    let want = schemas::HistDoc::new(&fin.snapshot.ta.taus, ea, ta).expect("histograms are kept by default");
    assert_eq!(p["hist"], serde_json::to_value(&want).unwrap());
    assert_eq!(want.r_edges.len(), 89);
    for kind in ["ea", "ta"] {
        for (h, row) in p["hist"][kind].as_array().unwrap().iter().zip(p[kind].as_array().unwrap()) {
            assert_eq!(h["t"], row["t"]);
            let counts: Vec<u64> = h["counts"].as_array().unwrap().iter().map(|c| c.as_u64().unwrap()).collect();
            assert_eq!(counts.len(), 90);
            assert_eq!(counts.iter().sum::<u64>(), row["count"].as_u64().unwrap(), "{kind} at t = {}", row["t"]);
        }
    }
    let (code, table, err) = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "hist-csv"]);
    assert_eq!(code, 0, "{err}");
    let mut lines = table.lines();
    assert_eq!(lines.next(), Some("density,radius,kind,t,bin,r_lo,r_hi,count,fraction,probability_density"));
    let first: Vec<Vec<&str>> =
        lines.map(|l| l.split(',').collect::<Vec<_>>()).filter(|f| f[0] == "0.1" && f[1] == "1").collect();
    assert_eq!(first.len(), 2 * want.ta.len() * 90);
    let ta_row = &first[want.ea.len() * 90 + 90 * 10..][..90];
    for (bin, f) in ta_row.iter().enumerate() {
        assert_eq!((f[2], f[4].parse::<usize>().unwrap()), ("ta", bin));
        assert_eq!(f[7].parse::<u64>().unwrap(), want.ta[10].counts[bin]);
        if bin == 89 {
            assert!(f[6].is_empty() && f[9].is_empty(), "the last bin has no upper edge: {f:?}");
        } else if f[7] != "0" {
            let (lo, hi, density): (f64, f64, f64) =
                (f[5].parse().unwrap(), f[6].parse().unwrap(), f[9].parse().unwrap());
            let fraction: f64 = f[8].parse().unwrap();
            assert!((density * (hi - lo) / fraction - 1.0).abs() < 1e-12, "{f:?}");
        }
    }
}

/// A loopback port bound and never listened on (connections to it are refused, and no
/// other socket can bind it while the descriptor is open): the descriptor and the port.
fn a_closed_port() -> (std::os::fd::OwnedFd, u16) {
    use std::os::fd::FromRawFd;
    // SAFETY: plain socket calls on a descriptor this function creates and hands back
    // owned; the address structures are fully initialised with their true sizes.
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_STREAM, 0);
        assert!(fd >= 0, "socket: {}", std::io::Error::last_os_error());
        let fd = std::os::fd::OwnedFd::from_raw_fd(fd);
        let mut addr: libc::sockaddr_in = std::mem::zeroed();
        addr.sin_family = libc::AF_INET as libc::sa_family_t;
        addr.sin_addr.s_addr = u32::from(std::net::Ipv4Addr::LOCALHOST).to_be();
        let len = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
        use std::os::fd::AsRawFd;
        let bound = libc::bind(fd.as_raw_fd(), (&raw const addr).cast(), len);
        assert_eq!(bound, 0, "bind: {}", std::io::Error::last_os_error());
        let mut got: libc::sockaddr_in = std::mem::zeroed();
        let mut got_len = len;
        let named = libc::getsockname(fd.as_raw_fd(), (&raw mut got).cast(), &mut got_len);
        assert_eq!(named, 0, "getsockname: {}", std::io::Error::last_os_error());
        (fd, u16::from_be(got.sin_port))
    }
}

/// Whether `GET /health` is answered 200 on a new connection within `wait`.
fn answers_health(addr: &str, wait: Duration) -> bool {
    use std::io::{Read, Write};
    let Ok(sock) = addr.parse() else { return false };
    let Ok(mut s) = std::net::TcpStream::connect_timeout(&sock, wait) else { return false };
    let _ = s.set_read_timeout(Some(wait));
    if s.write_all(b"GET /health HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").is_err() {
        return false;
    }
    let mut head = [0u8; 12];
    s.read_exact(&mut head).is_ok() && &head == b"HTTP/1.1 200"
}

#[test]
fn connections_that_never_send_a_whole_request_are_closed_and_cannot_lock_workers_out() {
    use std::io::{Read, Write};
    let dir = scratch("stalled-connections");
    let camp = init(&dir, SPEC);
    // A login node's descriptors are few (soft limit 1024): here 128, and more
    // connections than that which never send a byte (clients stopped or cut off
    // mid-request, nodes that died). Until they were closed after a while, they held
    // their descriptors for good, and the coordinator could accept no other.
    let server = Server::start_with_open_files(&camp, &[], Some((128, 128)));
    let mut idle = Vec::new();
    for _ in 0..200 {
        match std::net::TcpStream::connect_timeout(&server.addr.parse().unwrap(), Duration::from_secs(2)) {
            Ok(s) => idle.push(s),
            Err(_) => break,
        }
    }
    assert!(idle.len() > 128, "only {} connections", idle.len());
    let started = Instant::now();
    assert!(!answers_health(&server.addr, Duration::from_secs(2)), "answered with every descriptor taken");
    // Closed 30 s after they opened: the coordinator answers again.
    let deadline = started + Duration::from_secs(45);
    while !answers_health(&server.addr, Duration::from_secs(3)) {
        assert!(Instant::now() < deadline, "no answer {:?} after the connections opened", started.elapsed());
    }
    let mut closed = 0;
    for s in &mut idle {
        s.set_nonblocking(true).unwrap();
        closed += usize::from(matches!(s.read(&mut [0u8; 1]), Ok(0)));
    }
    assert!(closed >= 100, "{closed} of {} idle connections closed", idle.len());
    drop(idle);

    // A body said to be larger than allowed is refused at once, before it is sent
    // (it was waited for).
    let mut s = std::net::TcpStream::connect(&server.addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let head = format!(
        "POST /v1/report HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {}\r\nContent-Length: 40000000\r\n\r\n",
        server.token
    );
    s.write_all(head.as_bytes()).unwrap();
    let mut answer = [0u8; 12];
    s.read_exact(&mut answer).expect("an answer before the body");
    assert_eq!(&answer, b"HTTP/1.1 413");
}

/// A SIGTERM sent as soon as the coordinator has said where it listens is a clean
/// stop (exit 0, "stopped" said), every time: the signals were caught only once it
/// served, and one sent before killed it (CI caught it once in the test below).
#[test]
fn a_coordinator_stopped_as_soon_as_it_listens_stops_cleanly() {
    let dir = scratch("stop-at-once");
    let camp = init(&dir, SPEC);
    for _ in 0..20 {
        let said = Server::start(&camp, &[]).stop();
        assert!(said.contains("meander serve: stopped"), "{said}");
    }
}

/// A stop does not wait for requests that stall on their way in: a head never
/// finished and a body stopped halfway are cut after `STOP_WAIT` (5 s), unanswered,
/// and it stops cleanly; it waited up to 30 s for the head and a minute for the body.
#[test]
fn a_stop_cuts_requests_that_stall_on_their_way_in() {
    use std::io::Write;
    let dir = scratch("stop-stalled");
    let camp = init(&dir, SPEC);
    let server = Server::start(&camp, &[]);
    let lease = server.lease();
    let mut half_head = std::net::TcpStream::connect(&server.addr).unwrap();
    half_head.write_all(b"POST /v1/report HTTP/1.1\r\nHost: x\r\n").unwrap();
    let mut half_body = std::net::TcpStream::connect(&server.addr).unwrap();
    let head = format!(
        "POST /v1/report HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {}\r\nContent-Length: 100000\r\n\r\n",
        server.token
    );
    half_body.write_all(head.as_bytes()).unwrap();
    half_body.write_all(format!(r#"{{"lease_id":"{}","task_id":0,"#, lease.lease_id).as_bytes()).unwrap();
    // Both are being read when the stop comes.
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let said = server.stop();
    let took = started.elapsed();
    assert!(said.contains("meander serve: stopped"), "{said}");
    assert!(took < Duration::from_secs(15), "the stop took {took:?}");
    // Nothing was damaged: the campaign serves again.
    let again = Server::start(&camp, &[]);
    assert_eq!(again.get("/v1/task-counts").status, 200);
    again.stop();
    drop((half_head, half_body));
}

/// Nothing is leased once a stop has begun: a lease request that finishes arriving
/// after the SIGTERM is answered 204 (nothing leasable), so no lease can be lost with
/// a connection cut at the stop (it would cost its task a lease timeout and an attempt).
#[test]
fn nothing_is_leased_once_a_stop_has_begun() {
    use std::io::{Read, Write};
    let dir = scratch("stop-no-lease");
    let camp = init(&dir, SPEC);
    let server = Server::start(&camp, &[]);
    let body = br#"{"worker":"late","threads":1}"#;
    let mut s = std::net::TcpStream::connect(&server.addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let head = format!(
        "POST /v1/lease HTTP/1.1\r\nHost: x\r\nConnection: close\r\nAuthorization: Bearer {}\r\n\
         Content-Length: {}\r\n\r\n",
        server.token,
        body.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(&body[..5]).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: a signal to the child this test started.
    unsafe { libc::kill(server.child.id() as i32, libc::SIGTERM) };
    // Time for the stop to begin on a loaded machine, well within the 5 s the stop
    // waits for requests still arriving.
    std::thread::sleep(Duration::from_millis(2000));
    s.write_all(&body[5..]).unwrap();
    let mut answer = String::new();
    let _ = s.read_to_string(&mut answer);
    assert!(answer.starts_with("HTTP/1.1 204"), "{answer}");
    let said = server.stop();
    assert!(said.contains("meander serve: stopped"), "{said}");
    let again = Server::start(&camp, &[]);
    let counts = again.get("/v1/task-counts");
    assert!(counts.body.contains(r#""running":0"#), "{}", counts.body);
    again.stop();
}

/// The coordinator raises its soft limit of open files to the hard one (each
/// worker's connection takes one): started with 128 of a hard 1024, it runs with 1024.
#[test]
fn the_coordinator_takes_all_the_open_files_it_may() {
    let dir = scratch("open-files");
    let camp = init(&dir, SPEC);
    let server = Server::start_with_open_files(&camp, &[], Some((128, 1024)));
    let limits = std::fs::read_to_string(format!("/proc/{}/limits", server.child.id())).unwrap();
    let line = limits.lines().find(|l| l.starts_with("Max open files")).unwrap();
    let numbers: Vec<&str> = line.split_whitespace().skip(3).take(2).collect();
    assert_eq!(numbers, ["1024", "1024"], "{line}");
    server.stop();
}

#[test]
fn names_and_reasons_kept_by_the_coordinator_are_bounded() {
    // The coordinator keeps a lease's worker name and a failed task's reason in
    // memory: names of the body's size (32 MiB) on every task would fill it.
    let dir = scratch("bounded-strings");
    let camp = init(&dir, SPEC);
    let server = Server::start(&camp, &[]);
    let r = server.post("/v1/lease", format!(r#"{{"worker":"{}","threads":1}}"#, "w".repeat(257)).as_bytes());
    assert_eq!(r.status, 400, "{}", r.body);
    assert!(r.body.contains("a name of 257 bytes; at most 256"), "{}", r.body);
    // A long failure reason is kept cut, and says so.
    let reason = "r".repeat(12_000);
    for _ in 0..2 {
        let lease = server.lease();
        assert_eq!(lease.task.task_id, 0);
        let body = format!(r#"{{"lease_id":"{}","task_id":0,"reason":"{reason}"}}"#, lease.lease_id);
        assert_eq!(server.post("/v1/fail", body.as_bytes()).status, 200);
    }
    server.stop();
    let kept = failure_reasons(&camp);
    assert_eq!(kept.len(), 1);
    assert!(kept[0].len() < 5000 && kept[0].ends_with("(7904 more bytes not kept)"), "{}", &kept[0][4000..]);
}

#[test]
fn coordinator_sigkill_loses_nothing_acknowledged() {
    let dir = scratch("sigkill");
    let camp = init(&dir, SPEC);
    let mut server = Server::start(&camp, &["--lease-timeout", "5s", "--heartbeat", "1s"]);
    let a = server.lease();
    let b = server.lease();
    let ra = report(&a, 1, 20.0, false);
    assert_eq!(server.post_json("/v1/report", &ra).status, 200);
    let rb = report(&b, 1, 1e9, true);
    assert_eq!(server.post_json("/v1/report", &rb).status, 200);
    server.kill9();

    // Status and results work without a coordinator.
    let s = status_json(&camp);
    assert_eq!((s["tasks"]["done"].as_u64(), s["tasks"]["running"].as_u64()), (Some(1), Some(1)));
    let before = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "json"]).1;
    assert_eq!(integrity(&camp), "ok");

    // Restarted on the same folder: same address, the running lease still holds.
    let old = server.url.clone();
    let server = Server::start(&camp, &["--lease-timeout", "5s", "--heartbeat", "1s"]);
    assert_eq!(server.url, old, "a restarted coordinator keeps its address");
    let ra2 = report(&a, 2, 30.0, false);
    let r = server.post_json("/v1/report", &ra2);
    assert_eq!(r.status, 200, "{}", r.body);
    // An older report of the lease is refused; the replay of the completion is
    // answered as accepted after the restart too (the_replay_of_a_completing_report_...).
    assert_eq!(server.post_json("/v1/report", &ra).status, 409);
    assert_eq!(server.post_json("/v1/report", &rb).status, 200);
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["done"], 1);
    // Through the serving coordinator now (GET /v1/results), with lags that have no
    // pairs yet (written `null`).
    let (code, after, err) = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "json"]);
    assert_eq!(code, 0, "{err}");
    assert!(after.contains(r#""msd":null"#), "a partial task leaves long lags empty");
    assert_ne!(before, after, "the new report is merged");
    // The next lease hands out neither the done task nor the running one.
    let c = server.lease();
    assert!(c.task.task_id != a.task.task_id && c.task.task_id != b.task.task_id);

    // SIGTERM: a clean stop (exit 0, pid file gone, URL kept for the next start).
    let out = server.stop();
    assert!(out.contains("meander serve: stopped; "), "{out}");
    assert!(!camp.join("coordinator.pid").exists());
    assert!(camp.join("coordinator.url").exists());
    assert_eq!(integrity(&camp), "ok");
    let direct = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "json"]).1;
    assert_eq!(after, direct, "the results the coordinator served are those in its database");
}

/// Reports hitting the coordinator at once, so that its writer decides many in one
/// transaction: every report sent three times, the four reports of each lease racing
/// each other. A report is merged at most once (a copy of the lease's last accepted
/// one is answered as accepted, a replay, and not merged again), the last report of
/// every lease always, and the database holds exactly that report, whatever the
/// batches were.
#[test]
fn concurrent_reports_replays_and_races_count_once() {
    use std::collections::HashMap;
    use std::sync::{Arc, Barrier, Mutex};
    let dir = scratch("batch");
    let camp = init(&dir, SPEC);
    let server = Server::start(&camp, &[]);
    let leases: Vec<_> = (0..6).map(|_| server.lease()).collect();
    let mut reports = HashMap::new();
    let mut sends = Vec::new();
    for (i, l) in leases.iter().enumerate() {
        for seq in 1..=4u64 {
            // Even leases complete their task with their last report.
            let done = seq == 4 && i % 2 == 0;
            let r = report(l, seq, if done { 1e9 } else { 10.0 * seq as f64 }, done);
            let body = serde_json::to_string(&r).unwrap();
            sends.extend((0..3).map(|_| (i, seq, body.clone())));
            reports.insert((i, seq), r);
        }
    }
    // A fixed shuffle: replays and later seqs interleave with everything.
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for k in (1..sends.len()).rev() {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        sends.swap(k, (state >> 33) as usize % (k + 1));
    }
    const THREADS: usize = 24;
    let start = Arc::new(Barrier::new(THREADS));
    let answers = Arc::new(Mutex::new(Vec::new()));
    let shares: Vec<Vec<_>> = (0..THREADS).map(|t| sends.iter().skip(t).step_by(THREADS).cloned().collect()).collect();
    let threads: Vec<_> = shares
        .into_iter()
        .map(|share| {
            let (start, answers) = (start.clone(), answers.clone());
            let (addr, token) = (server.addr.clone(), server.token.clone());
            std::thread::spawn(move || {
                start.wait();
                for (i, seq, body) in share {
                    let r = http(&addr, "POST", "/v1/report", Some(&token), body.as_bytes());
                    answers.lock().unwrap().push((i, seq, r.status, r.body));
                }
            })
        })
        .collect();
    for t in threads {
        t.join().unwrap();
    }
    let answers = answers.lock().unwrap();
    assert_eq!(answers.len(), sends.len());
    let mut accepted: HashMap<(usize, u64), u32> = HashMap::new();
    for (i, seq, status, body) in answers.iter() {
        assert!(*status == 200 || *status == 409, "lease {i} seq {seq}: {status} {body}");
        if *status == 200 {
            *accepted.entry((*i, *seq)).or_default() += 1;
        }
    }
    // A copy of the lease's last accepted report is answered as accepted too (its
    // replay), but merged only once: the database holds exactly one report of each.
    for (i, l) in leases.iter().enumerate() {
        // Seq 4 advances past every other seq: its first copy is always accepted, and
        // the two others are replays of the last accepted report.
        assert_eq!(accepted.get(&(i, 4)), Some(&3), "lease {i}");
        let last = &reports[&(i, 4)];
        let (state, seq, time, snapshot, checkpoint) = task_row(&camp, l.task.task_id);
        assert_eq!(state, if i % 2 == 0 { "done" } else { "running" }, "lease {i}");
        assert_eq!(seq, Some(4));
        assert_eq!(time, last.snapshot.simulated_time);
        assert_eq!(snapshot.as_deref(), Some(serde_json::to_string(&last.snapshot).unwrap().as_str()));
        assert_eq!(checkpoint.as_deref(), Some(last.checkpoint.as_str()));
    }
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["done"], 3, "{s}");
    let total: f64 = s["points"].as_array().unwrap().iter().map(|p| p["simulated_time"].as_f64().unwrap()).sum();
    let want: f64 = (0..leases.len()).map(|i| reports[&(i, 4)].snapshot.simulated_time).sum();
    assert!((total - want).abs() <= 1e-9 * want, "{total} != {want}");
    assert_eq!(integrity(&camp), "ok");
    let out = server.stop();
    let stats = out.lines().find(|l| l.starts_with("meander serve: stopped; ")).unwrap_or_else(|| panic!("{out}"));
    eprintln!("FARM {} concurrent reports: {stats}", sends.len());
}

#[test]
fn bench_farm_runs_bounded() {
    let dir = scratch("bench");
    let camp = dir.join("camp");
    let (code, out, err) = meander(&[
        "bench-farm",
        "--workers",
        "20",
        "--tasks",
        "40",
        "--reports-per-task",
        "3",
        "--max-seconds",
        "30",
        "--dir",
        camp.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("reports accepted 120  refused 0"), "{out}");
    assert!(out.contains("p99"), "{out}");
    let s = status_json(&camp);
    assert_eq!(s["tasks"]["done"], 40);
    assert_eq!(integrity(&camp), "ok");
}

/// A task out of attempts stays failed across restarts, and `meander retry` (refused
/// while a coordinator serves) queues it again with its attempts reset and its last
/// checkpoint kept; the next coordinator leases it from that checkpoint.
#[test]
fn retry_queues_failed_tasks_again_from_their_checkpoints() {
    let dir = scratch("retry");
    let camp = init(&dir, SPEC);
    let c = camp.to_str().unwrap();
    let (code, out, _) = meander(&["retry", "--dir", c]);
    assert_eq!((code, out.trim()), (0, format!("no failed task in {c}").as_str()));
    let server = Server::start(&camp, &[]);
    let fail = |server: &Server, lease: &LeaseResponse| {
        let body = format!(r#"{{"lease_id":"{}","task_id":{},"reason":"boom"}}"#, lease.lease_id, lease.task.task_id);
        assert_eq!(server.post("/v1/fail", body.as_bytes()).status, 200);
    };
    // Task 0 reports progress (a checkpoint), then fails twice (max_attempts = 2).
    let first = server.lease();
    assert_eq!(first.task.task_id, 0);
    let (checkpoint, snapshot) = progress(&first.task, 5.0);
    let req = ReportRequest { lease_id: first.lease_id.clone(), task_id: 0, seq: 1, snapshot, checkpoint, done: false };
    assert_eq!(server.post_json("/v1/report", &req).status, 200);
    fail(&server, &first);
    let second = server.lease();
    assert_eq!(second.task.task_id, 0);
    fail(&server, &second);
    assert_eq!(status_json(&camp)["tasks"]["failed"], 1);
    let (code, _, err) = meander(&["retry", "--dir", c]);
    assert_ne!(code, 0);
    assert!(err.contains("a coordinator is serving") && err.contains("stop it first"), "{err}");
    server.stop();
    let (code, out, err) = meander(&["retry", "--dir", c]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("1 failed task(s)"), "{out}");
    assert_eq!(status_json(&camp)["tasks"]["failed"], 0);
    assert_eq!(support::attempts(&camp)[0], 0);
    let server = Server::start(&camp, &[]);
    let again = server.lease();
    assert_eq!(again.task.task_id, 0, "the retried task is first in the queue again");
    let resumed: schemas::TaskCheckpoint =
        serde_json::from_str(again.checkpoint.as_deref().expect("its checkpoint was kept")).unwrap();
    assert_eq!(resumed.task_id, 0);
    // Out of attempts again (a checkpoint that cannot be resumed fails every
    // attempt): `--from-scratch` forgets the checkpoint and the partial result too,
    // so the task starts again from t = 0 and counts nothing meanwhile.
    fail(&server, &again);
    fail(&server, &server.lease());
    server.stop();
    let point_time = |camp: &Path| status_json(camp)["points"][0]["simulated_time"].as_f64().unwrap();
    assert!(point_time(&camp) > 0.0);
    let (code, out, err) = meander(&["retry", "--dir", c, "--from-scratch"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("1 failed task(s)") && out.contains("queued again, from the start"), "{out}");
    assert_eq!(point_time(&camp), 0.0);
    let results = meander(&["results", "--dir", c, "--format", "json"]).1;
    let results: serde_json::Value = serde_json::from_str(&results).unwrap();
    assert_eq!(results["points"][0]["tasks_done"], 0);
    assert!(results["points"][0]["ta"].as_array().unwrap().iter().all(|r| r["count"] == 0), "{results}");
    let server = Server::start(&camp, &[]);
    let fresh = server.lease();
    assert_eq!((fresh.task.task_id, fresh.checkpoint.is_none()), (0, true));
    server.stop();
}

/// Another campaign's coordinator on the port this campaign's URL file names (its own
/// coordinator was killed, and the port taken since): its token is refused, and the
/// message says what that means instead of a bare 401.
#[test]
fn another_campaigns_coordinator_on_a_stale_port_is_named_as_such() {
    let dir = scratch("stale-port");
    let (mine, theirs) = (dir.join("mine"), dir.join("theirs"));
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::create_dir_all(&theirs).unwrap();
    let (mine, theirs) = (init(&mine, SPEC), init(&theirs, SPEC));
    let server = Server::start(&theirs, &[]);
    std::fs::write(mine.join("coordinator.url"), format!("{}\n", server.url)).unwrap();
    let (code, out, err) = meander(&["status", "--dir", mine.to_str().unwrap(), "--json"]);
    assert_ne!(code, 0, "another campaign's status was taken for this one's: {out}");
    assert!(err.contains("HTTP 401") && err.contains("serves another campaign"), "{err}");
    server.stop();
}

/// A command that opens campaign.db itself (no coordinator serving) holds the
/// folder's lock shared while it reads; a coordinator started meanwhile waits for it
/// to finish instead of opening the database beside it, then serves.
#[test]
fn a_coordinator_waits_for_a_command_reading_its_database() {
    use std::os::unix::io::AsRawFd;
    let dir = scratch("reader");
    let camp = init(&dir, SPEC);
    // As `meander status` holds it while it reads the database (creating the file
    // in a campaign no coordinator has served yet).
    let mut reader = std::fs::OpenOptions::new();
    let reader = reader.create(true).truncate(false).write(true).open(camp.join("coordinator.lock")).unwrap();
    // SAFETY: flock on a file descriptor this test owns.
    assert_eq!(unsafe { libc::flock(reader.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) }, 0);
    let done_reading = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(2));
        drop(reader);
    });
    let started = Instant::now();
    let server = Server::start(&camp, &[]);
    let took = started.elapsed();
    done_reading.join().unwrap();
    assert!(took >= Duration::from_secs(2), "the coordinator started beside the reader after {took:?}");
    assert_eq!(status_json(&camp)["tasks"]["queued"], 8);
    server.stop();
}

/// `status` (like `results` and `slurm`) never opens campaign.db beside a live
/// coordinator (DESIGN.md: on NFS or Lustre it may run on another host). A stopped
/// one, whose port the kernel still accepts connections on, is reported in one line
/// after the health wait instead of read around; a process that holds the folder's
/// lock while no coordinator answers is waited for, and reported if it neither
/// answers nor lets go (`slurm submit` without a URL file too); once it lets go, or
/// the coordinator is dead, or a program that never answers took a cleanly stopped
/// coordinator's port, the database is read.
#[test]
fn a_coordinator_that_does_not_answer_is_never_read_around() {
    use std::os::unix::io::AsRawFd;
    let dir = scratch("silent");
    let camp = init(&dir, SPEC);
    let c = camp.to_str().unwrap();
    let mut server = Server::start(&camp, &[]);
    let pid = server.child.id() as i32;
    // SAFETY: signals to the child this test started.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let started = Instant::now();
    let (code, out, err) = meander(&["status", "--dir", c, "--json"]);
    let took = started.elapsed();
    unsafe { libc::kill(pid, libc::SIGCONT) };
    assert_ne!(code, 0, "a stopped coordinator's campaign was read: {out}");
    assert!(err.contains("did not answer within 10 s") && err.contains("campaign.db is not read"), "{err}");
    assert!(err.contains(&format!("pid {pid}")), "{err}");
    assert!(took >= Duration::from_secs(9) && took < Duration::from_secs(30), "{took:?}");
    // Resumed, it answers again.
    let (code, out, err) = meander(&["status", "--dir", c, "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("meander.status/1"), "{out}");

    // Killed: its URL file stays, its port is closed and its lock released, so the
    // database is read.
    server.kill9();
    assert!(camp.join("coordinator.url").exists());
    // From here the URL names a port this test holds closed: the killed coordinator's
    // port is free for any other test's coordinator to bind meanwhile, and one that
    // did would answer the health probe.
    let (_closed, closed_port) = a_closed_port();
    std::fs::write(camp.join("coordinator.url"), format!("http://127.0.0.1:{closed_port}\n")).unwrap();
    assert_eq!(status_json(&camp)["tasks"]["queued"], 8);

    // Another process holds the lock (as a coordinator starting up would): waited
    // for, then read once it lets go...
    let lock = std::fs::File::open(camp.join("coordinator.lock")).unwrap();
    // SAFETY: flock on a file descriptor this test owns.
    assert_eq!(unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) }, 0);
    // Runs meander with `args` while the lock is held, lets go after 2 s, and
    // returns what it did.
    let held_for_2s = |args: &[&str]| {
        let child = meander_command()
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_secs(2));
        unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_UN) };
        child.wait_with_output().unwrap()
    };
    let started = Instant::now();
    let waited = held_for_2s(&["status", "--dir", c, "--json"]);
    let (out, err) = (String::from_utf8_lossy(&waited.stdout), String::from_utf8_lossy(&waited.stderr));
    assert!(waited.status.success(), "{err}");
    assert!(err.contains("waiting (at most 30 s) for the process holding"), "{err}");
    assert!(out.contains("meander.status/1") && started.elapsed() >= Duration::from_secs(2), "{out}");
    // ... and reported if it does not.
    assert_eq!(unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) }, 0);
    let started = Instant::now();
    let (code, out, err) = meander(&["status", "--dir", c, "--json"]);
    let took = started.elapsed();
    assert_ne!(code, 0, "read beside the lock holder: {out}");
    assert!(err.contains("no coordinator answers at its URL") && err.contains("not opened beside it"), "{err}");
    assert!(took >= Duration::from_secs(30) && took < Duration::from_secs(45), "{took:?}");
    // `slurm submit` without a URL file waits for the holder too (a coordinator job
    // that has just started) instead of reading the database beside it.
    std::fs::remove_file(camp.join("coordinator.url")).unwrap();
    let refused = held_for_2s(&[
        "slurm",
        "submit",
        "--dir",
        c,
        "--jobs",
        "1",
        "--time",
        "00:10:00",
        "--cpus-per-task",
        "1",
        "--worker",
        "/bin/true",
    ]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{err}");
    assert!(err.contains("waiting (at most 30 s) for the process holding"), "{err}");
    assert!(err.contains("coordinator.url is missing: no coordinator is serving this campaign"), "{err}");
    assert_eq!(unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) }, 0);
    // A coordinator cannot start beside the holder either; once it lets go, it can.
    let mut beside = meander_command()
        .args(["serve", "--dir", c])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    exit_within(&mut beside, Duration::from_secs(10));
    let refused = beside.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    // The pid file is the SIGKILLed coordinator's, whose process is gone: the holder
    // is not named as a coordinator.
    assert!(!refused.status.success() && err.contains("another process holds"), "{err}");
    drop(lock);
    let server = Server::start(&camp, &[]);
    assert_eq!(status_json(&camp)["tasks"]["queued"], 8);
    server.stop();

    // Stopped cleanly (no pid file, no lock), its port now taken by a program that
    // accepts and never answers: that is not a coordinator, so after the health
    // wait the database is read.
    assert!(!camp.join("coordinator.pid").exists());
    let squatter = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    std::fs::write(camp.join("coordinator.url"), format!("http://{}\n", squatter.local_addr().unwrap())).unwrap();
    let started = Instant::now();
    let (code, out, err) = meander(&["status", "--dir", c, "--json"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("meander.status/1") && started.elapsed() >= Duration::from_secs(9), "{out}");
    drop(squatter);
}

/// A worker sends a call again when its answer was lost (the connection dropped
/// after the coordinator committed, or the coordinator was SIGKILLed between its
/// commit and its answer). The exact replay of the lease's last accepted report is
/// answered 200 again, before and after a restart (the lease and its seq are in the
/// database), and so are the replays of the report that completed a task and of a
/// release; none is merged twice. (They got a 409, and the worker dropped a task it
/// still held, whose lease then expired and cost an attempt.)
#[test]
fn a_call_whose_answer_was_lost_is_answered_again_and_counted_once() {
    let dir = scratch("replay");
    let camp = init(&dir, SPEC);
    let mut server = Server::start(&camp, &["--lease-timeout", "5s", "--heartbeat", "1s"]);
    let (a, b, c) = (server.lease(), server.lease(), server.lease());
    let total = |camp: &std::path::Path| -> f64 {
        status_json(camp)["points"].as_array().unwrap().iter().map(|p| p["simulated_time"].as_f64().unwrap()).sum()
    };
    let ra = report(&a, 1, 10.0, false);
    assert_eq!(server.post_json("/v1/report", &ra).status, 200);
    let row = task_row(&camp, a.task.task_id);
    let r = server.post_json("/v1/report", &ra);
    assert_eq!(r.status, 200, "{}", r.body);
    let ack: ReportResponse = serde_json::from_str(&r.body).unwrap();
    assert!(ack.accepted && ack.lease_expires_ms > 0, "{}", r.body);
    assert_eq!(task_row(&camp, a.task.task_id), row, "a replay is not stored again");
    // A completion and a release, each sent twice.
    let rb = report(&b, 1, 1e9, true);
    assert_eq!(server.post_json("/v1/report", &rb).status, 200);
    let r = server.post_json("/v1/report", &rb);
    assert_eq!(r.status, 200, "{}", r.body);
    let ack: ReportResponse = serde_json::from_str(&r.body).unwrap();
    assert!(ack.accepted && ack.lease_expires_ms == 0, "answered as done: {}", r.body);
    let rc = report(&c, 1, 5.0, false);
    assert_eq!(server.post_json("/v1/report", &rc).status, 200);
    let rel = ReleaseRequest { lease_id: c.lease_id.clone(), task_id: c.task.task_id, checkpoint: None, seq: 2 };
    assert_eq!(server.post_json("/v1/release", &rel).status, 200);
    let again = server.lease();
    assert_eq!(again.task.task_id, c.task.task_id, "the released task is first in the queue");
    let r = server.post_json("/v1/release", &rel);
    assert_eq!(r.status, 200, "{}", r.body);
    let s = status_json(&camp);
    assert_eq!((s["tasks"]["done"].as_u64(), s["tasks"]["running"].as_u64()), (Some(1), Some(2)), "{s}");
    let want = ra.snapshot.simulated_time + rb.snapshot.simulated_time + rc.snapshot.simulated_time;
    assert_eq!(total(&camp), want, "a replay was merged twice");

    // SIGKILLed after its commit: the restarted coordinator recognises the replay of
    // the running lease's last report from the database.
    server.kill9();
    let server = Server::start(&camp, &["--lease-timeout", "5s", "--heartbeat", "1s"]);
    let r = server.post_json("/v1/report", &ra);
    assert_eq!(r.status, 200, "{}", r.body);
    assert_eq!(task_row(&camp, a.task.task_id), row);
    let ra2 = report(&a, 2, 20.0, false);
    assert_eq!(server.post_json("/v1/report", &ra2).status, 200);
    assert_eq!(server.post_json("/v1/report", &ra).status, 409, "an older seq is still refused");
    // The re-leased task's new lease was not released by the old lease's replay.
    let rn = report(&again, 1, 6.0, false);
    assert_eq!(server.post_json("/v1/report", &rn).status, 200);
    assert_eq!(support::attempts(&camp), vec![0; 8]);
    assert_eq!(integrity(&camp), "ok");
    server.stop();
}

/// The coordinator SIGKILLed after it acknowledged the report that completed a task
/// (and the release that ended another lease), then restarted: a worker whose answer
/// was lost sends that call again, and the restarted coordinator answers it as the
/// first copy was (200, the report as done), merging nothing again. It remembered
/// those ended leases in memory only, so the replays got a 409, and the worker logged
/// its completed task as dropped. Anything but the exact replay is still refused.
#[test]
fn the_replay_of_a_completing_report_is_answered_again_after_a_sigkill_and_restart() {
    let dir = scratch("replay-restart");
    let camp = init(&dir, SPEC);
    let args = ["--lease-timeout", "5s", "--heartbeat", "1s"];
    let mut server = Server::start(&camp, &args);
    let (a, b) = (server.lease(), server.lease());
    let total = |camp: &Path| -> f64 {
        status_json(camp)["points"].as_array().unwrap().iter().map(|p| p["simulated_time"].as_f64().unwrap()).sum()
    };
    let ra = report(&a, 1, 1e9, true);
    let r = server.post_json("/v1/report", &ra);
    assert_eq!(r.status, 200, "{}", r.body);
    let rb = report(&b, 1, 5.0, false);
    assert_eq!(server.post_json("/v1/report", &rb).status, 200);
    let rel = ReleaseRequest { lease_id: b.lease_id.clone(), task_id: b.task.task_id, checkpoint: None, seq: 2 };
    assert_eq!(server.post_json("/v1/release", &rel).status, 200);
    let done_row = task_row(&camp, a.task.task_id);
    assert_eq!(done_row.0, "done");
    let (before, want) = (total(&camp), ra.snapshot.simulated_time + rb.snapshot.simulated_time);
    assert_eq!(before, want);
    server.kill9();

    let server = Server::start(&camp, &args);
    let r = server.post_json("/v1/report", &ra);
    assert_eq!(r.status, 200, "the replay of the completing report after a restart: {}", r.body);
    let ack: ReportResponse = serde_json::from_str(&r.body).unwrap();
    assert!(ack.accepted && ack.lease_expires_ms == 0, "answered as done: {}", r.body);
    let r = server.post_json("/v1/release", &rel);
    assert_eq!(r.status, 200, "the replay of the release after a restart: {}", r.body);
    // The released task is leased again; the old lease's release replayed once more
    // leaves the new lease alone.
    let again = server.lease();
    assert_eq!(again.task.task_id, b.task.task_id);
    assert_eq!(server.post_json("/v1/release", &rel).status, 200);
    let ok = server.post_json("/v1/heartbeat", &HeartbeatRequest { lease_id: again.lease_id.clone() });
    assert_eq!(ok.status, 200, "the new lease was ended by the old one's replay: {}", ok.body);

    // Not that report: another seq, not `done`, another lease, another task's lease.
    let mut other_seq = ra.clone();
    other_seq.seq = 2;
    let mut not_done = ra.clone();
    not_done.done = false;
    let mut other_lease = ra.clone();
    other_lease.lease_id = "0123456789abcdef0123456789abcdef".into();
    let mut releasing_lease = ra.clone();
    releasing_lease.lease_id = b.lease_id.clone();
    for (what, body) in [
        ("another seq", &other_seq),
        ("not done", &not_done),
        ("an unknown lease", &other_lease),
        ("b's lease", &releasing_lease),
    ] {
        let r = server.post_json("/v1/report", body);
        assert_eq!(r.status, 409, "{what}: {}", r.body);
    }
    let mut rel_other_seq = rel.clone();
    rel_other_seq.seq = 3;
    assert_eq!(server.post_json("/v1/release", &rel_other_seq).status, 409, "a release with another seq");
    let rel_of_completing =
        ReleaseRequest { lease_id: a.lease_id.clone(), task_id: a.task.task_id, checkpoint: None, seq: 1 };
    assert_eq!(server.post_json("/v1/release", &rel_of_completing).status, 409, "a release is no report's replay");

    // Counted once: the done task's row, the totals, the attempts.
    assert_eq!(task_row(&camp, a.task.task_id), done_row);
    assert_eq!(total(&camp), before, "a replay was merged again");
    let s = status_json(&camp);
    assert_eq!((s["tasks"]["done"].as_u64(), s["tasks"]["running"].as_u64()), (Some(1), Some(1)), "{s}");
    assert_eq!(support::attempts(&camp), vec![0; 8]);
    assert_eq!(integrity(&camp), "ok");
    server.stop();
}

#[test]
fn a_campaign_made_before_histograms_opens_resumes_and_reports_as_it_was() {
    // What `meander init` and the workers wrote before displacement histograms: a
    // stored spec without `hist_bins_per_decade`, and states without histograms.
    // This build writes the same states when the setting is 0 (a state without
    // histograms has no key for them); the spec's line is taken out here.
    let dir = scratch("before-hist");
    let made_before = |name: &str| {
        let sub = dir.join(name);
        std::fs::create_dir_all(&sub).unwrap();
        let camp = init(&sub, &format!("hist_bins_per_decade = 0\n{SPEC}"));
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async {
            use sqlx::ConnectOptions;
            let mut c =
                sqlx::sqlite::SqliteConnectOptions::new().filename(camp.join("campaign.db")).connect().await.unwrap();
            let done = sqlx::query(
                "UPDATE meta SET value = replace(value, 'hist_bins_per_decade = 0\n', '') WHERE key = 'spec'",
            )
            .execute(&mut c)
            .await
            .unwrap();
            assert_eq!(done.rows_affected(), 1);
            let stored: String =
                sqlx::query_scalar("SELECT value FROM meta WHERE key = 'spec'").fetch_one(&mut c).await.unwrap();
            assert!(!stored.contains("hist"), "{stored}");
        });
        camp
    };
    let old_file = write(&dir.join("old.toml"), SPEC);
    let run = |camp: &Path| {
        let (code, out, err) = meander(&["run", &old_file, "--dir", camp.to_str().unwrap(), "--workers", "1"]);
        assert_eq!(code, 0, "meander run of the spec file the campaign was made from: {out}{err}");
    };
    let results = |camp: &Path| {
        let (code, out, err) = meander(&["results", "--dir", camp.to_str().unwrap(), "--format", "json"]);
        assert_eq!(code, 0, "{err}");
        out
    };

    // Interrupted: one task reported half way and released, then the rest run by
    // `meander run` of the spec file, which does not name the setting either.
    let camp = made_before("interrupted");
    let server = Server::start(&camp, &[]);
    let lease = server.lease();
    assert_eq!(lease.task.params.hist_bins_per_decade, 0);
    let half = report(&lease, 1, 20.0, false);
    assert!(!half.checkpoint.contains("hist") && !serde_json::to_string(&half.snapshot).unwrap().contains("hist"));
    assert_eq!(server.post_json("/v1/report", &half).status, 200);
    let release =
        ReleaseRequest { lease_id: lease.lease_id.clone(), task_id: lease.task.task_id, checkpoint: None, seq: 1 };
    assert_eq!(server.post_json("/v1/release", &release).status, 200);
    server.stop();
    assert!(status_json(&camp)["tasks"]["queued"].as_u64().unwrap() > 0);
    run(&camp);
    let resumed = results(&camp);
    assert!(resumed.contains("\"schema\":\"meander.results/2\"") && !resumed.contains("\"hist\""), "{resumed:.300}");
    assert_eq!(status_json(&camp)["tasks"]["done"], 8);

    // Uninterrupted, the same results bit for bit.
    let straight = made_before("straight");
    run(&straight);
    assert_eq!(results(&straight), resumed);
    // Its histograms cannot be turned on afterwards: that would change its results.
    let on = write(&dir.join("on.toml"), &format!("hist_bins_per_decade = 8\n{SPEC}"));
    let (code, _, err) = meander(&["init", &on, "--dir", straight.to_str().unwrap(), "--extend"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("hist_bins_per_decade: 0 -> 8"), "{err}");
}
