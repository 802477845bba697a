//! Reading a `POST /v1/report` body (`schemas::ReportRequest`) without lexing the
//! snapshot twice. Through serde the ~10 kB snapshot would be lexed once to find
//! where it ends (a `RawValue` is validated) and once more when it is checked. Here
//! it is only delimited (by its brackets and strings), because the check that
//! follows validates it anyway: it must be, byte for byte, the coordinator's own
//! serialisation of the checkpoint's snapshot, or else parse as a `TaskSnapshot`.
//! Every other value is parsed by serde_json where it stands, so it is read exactly
//! as the derived `Deserialize` would read it.
//!
//! Only the plain shape is read that way: one object with each of the six keys once,
//! unescaped, and the snapshot an object. Anything else (a missing, repeated,
//! unknown or escaped key, a body that is not one object, a bad value) goes to
//! serde, which either reads it the same way or gives the exact error.

use serde::de::DeserializeOwned;

/// A report's fields; `snapshot` is the snapshot's JSON text, not yet validated.
#[derive(Debug, PartialEq)]
pub struct ReportFields<'a> {
    pub lease_id: String,
    pub task_id: u64,
    pub seq: u64,
    pub snapshot: &'a [u8],
    pub checkpoint: String,
    pub done: bool,
}

/// The body as serde reads it (the fallback), with the snapshot raw.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ReportIn<'a> {
    lease_id: String,
    task_id: u64,
    seq: u64,
    #[serde(borrow)]
    snapshot: &'a serde_json::value::RawValue,
    checkpoint: String,
    done: bool,
}

/// The report's fields, or serde's error for a body that is not a report.
pub fn read(body: &[u8]) -> Result<ReportFields<'_>, serde_json::Error> {
    match scan(body) {
        Some(fields) => Ok(fields),
        None => by_serde(body),
    }
}

/// What the derived `Deserialize` makes of a body.
fn by_serde(body: &[u8]) -> Result<ReportFields<'_>, serde_json::Error> {
    let r: ReportIn = serde_json::from_slice(body)?;
    Ok(ReportFields {
        lease_id: r.lease_id,
        task_id: r.task_id,
        seq: r.seq,
        snapshot: r.snapshot.get().as_bytes(),
        checkpoint: r.checkpoint,
        done: r.done,
    })
}

fn skip_ws(b: &[u8], mut i: usize) -> usize {
    while matches!(b.get(i), Some(b' ' | b'\t' | b'\n' | b'\r')) {
        i += 1;
    }
    i
}

/// Just past the JSON string whose opening quote is at `i` (escapes skipped, not
/// checked); `None` if it does not end.
fn string_end(b: &[u8], i: usize) -> Option<usize> {
    let mut j = i + 1;
    loop {
        match *b.get(j)? {
            b'"' => return Some(j + 1),
            b'\\' => j += 2,
            _ => j += 1,
        }
    }
}

/// The bytes that delimit JSON values (quotes and brackets), for [`object_end`].
const DELIMITS: [bool; 256] = {
    let mut t = [false; 256];
    t[b'"' as usize] = true;
    t[b'{' as usize] = true;
    t[b'}' as usize] = true;
    t[b'[' as usize] = true;
    t[b']' as usize] = true;
    t
};

/// Just past the object that opens at `i`, found by its brackets and strings only.
fn object_end(b: &[u8], i: usize) -> Option<usize> {
    if b.get(i) != Some(&b'{') {
        return None;
    }
    let (mut depth, mut j) = (0usize, i);
    loop {
        // Most of a snapshot is digits: jump to the next delimiter in one tight loop.
        j += b.get(j..)?.iter().position(|&c| DELIMITS[c as usize])?;
        match *b.get(j)? {
            b'"' => {
                j = string_end(b, j)?;
                continue;
            }
            b'{' | b'[' => depth += 1,
            _ => {
                // Starts at 1 (the opening brace) and stops at 0: never below.
                depth -= 1;
                if depth == 0 {
                    return Some(j + 1);
                }
            }
        }
        j += 1;
    }
}

/// The JSON value at `*i` read by serde_json as `T`; moves `*i` just past it.
fn value<T: DeserializeOwned>(b: &[u8], i: &mut usize) -> Option<T> {
    let mut values = serde_json::Deserializer::from_slice(b.get(*i..)?).into_iter::<T>();
    let v = values.next()?.ok()?;
    *i += values.byte_offset();
    Some(v)
}

fn once<T>(slot: &mut Option<T>, v: Option<T>) -> Option<()> {
    if slot.is_some() {
        return None;
    }
    *slot = Some(v?);
    Some(())
}

/// The plain shape, read by hand; `None` for anything else.
fn scan(b: &[u8]) -> Option<ReportFields<'_>> {
    let mut i = skip_ws(b, 0);
    if b.get(i) != Some(&b'{') {
        return None;
    }
    i += 1;
    let (mut lease_id, mut task_id, mut seq, mut snapshot, mut checkpoint, mut done) =
        (None, None, None, None, None, None);
    loop {
        i = skip_ws(b, i);
        if b.get(i) != Some(&b'"') {
            return None;
        }
        let end = string_end(b, i)?;
        let key = b.get(i + 1..end - 1)?;
        i = skip_ws(b, end);
        if b.get(i) != Some(&b':') {
            return None;
        }
        i = skip_ws(b, i + 1);
        match key {
            b"lease_id" => once(&mut lease_id, value(b, &mut i))?,
            b"task_id" => once(&mut task_id, value(b, &mut i))?,
            b"seq" => once(&mut seq, value(b, &mut i))?,
            b"checkpoint" => once(&mut checkpoint, value(b, &mut i))?,
            b"done" => once(&mut done, value(b, &mut i))?,
            b"snapshot" => {
                let start = i;
                i = object_end(b, start)?;
                once(&mut snapshot, b.get(start..i))?;
            }
            // Unknown, or escaped (serde decodes the escapes before matching).
            _ => return None,
        }
        i = skip_ws(b, i);
        match b.get(i) {
            Some(b',') => i += 1,
            Some(b'}') => break,
            _ => return None,
        }
    }
    if skip_ws(b, i + 1) != b.len() {
        return None;
    }
    Some(ReportFields {
        lease_id: lease_id?,
        task_id: task_id?,
        seq: seq?,
        snapshot: snapshot?,
        checkpoint: checkpoint?,
        done: done?,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use schemas::{CampaignSpec, ReportRequest, TaskCheckpoint, TaskSnapshot};
    use sim_core::{NoObserver, RunLimit, Tracer};

    /// The tracers of task 0 of a one-point campaign (time 50), run to `until`.
    pub(crate) fn tracers(count: u32, until: f64) -> Vec<Tracer> {
        let spec = CampaignSpec::from_toml(&format!(
            "name = 't'\nrule = 'wall-follow'\ntime = 50\n[grid]\ndensity = [0.2]\nradius = [1.5]\nseeds = 1\n[run]\ntracers_per_task = {count}\n"
        ))
        .unwrap();
        let task = spec.task_spec(0, spec.points()[0], 0);
        (0..count)
            .map(|j| {
                let (mut t, mut c) = task.new_tracer(j).unwrap();
                t.run(&mut c, RunLimit { until: Some(until), max_events: None }, &mut NoObserver);
                t
            })
            .collect()
    }

    /// A real report body (small: one tracer, a short run).
    fn body() -> String {
        let tracers = tracers(1, 10.0);
        let r = ReportRequest {
            lease_id: "l\"1\\x".into(),
            task_id: 0,
            seq: 3,
            snapshot: TaskSnapshot::of(0, &tracers).expect("snapshot"),
            checkpoint: TaskCheckpoint::new(0, tracers).to_json(),
            done: false,
        };
        serde_json::to_string(&r).unwrap()
    }

    #[derive(Debug, PartialEq)]
    enum Scan {
        /// Left to serde.
        No,
        /// Read as serde reads it.
        Same,
        /// Read where serde refuses the body, because the snapshot is not JSON.
        BadSnapshot,
    }

    /// The scan never reads a body otherwise than serde: where it gives fields,
    /// serde gives the same, or refuses only because the snapshot is not JSON
    /// (which the caller's check then refuses: not its serialisation, no parse).
    fn compare(b: &[u8]) -> Scan {
        let Some(fields) = scan(b) else { return Scan::No };
        match by_serde(b).ok() {
            Some(want) => {
                assert_eq!(fields, want, "{}", String::from_utf8_lossy(b));
                Scan::Same
            }
            None => {
                assert!(
                    serde_json::from_slice::<serde::de::IgnoredAny>(fields.snapshot).is_err(),
                    "scanned a body serde refuses: {}",
                    String::from_utf8_lossy(b)
                );
                Scan::BadSnapshot
            }
        }
    }

    fn agrees(b: &[u8]) -> bool {
        compare(b) == Scan::Same
    }

    #[test]
    fn the_plain_shape_is_scanned_as_serde_reads_it() {
        let body = body();
        assert!(agrees(body.as_bytes()), "a worker's own body must take the scan");
        // The same fields in reverse order, with whitespace between all tokens.
        let r = scan(body.as_bytes()).unwrap();
        let text = |k: &str| match k {
            "lease_id" => serde_json::to_string(&r.lease_id).unwrap(),
            "task_id" => r.task_id.to_string(),
            "seq" => r.seq.to_string(),
            "snapshot" => String::from_utf8(r.snapshot.to_vec()).unwrap(),
            "checkpoint" => serde_json::to_string(&r.checkpoint).unwrap(),
            _ => r.done.to_string(),
        };
        let keys = ["done", "checkpoint", "snapshot", "seq", "task_id", "lease_id"];
        let parts: Vec<String> = keys.iter().map(|k| format!("\"{k}\" :\n {} ", text(k))).collect();
        let spaced = format!(" \t{{ {} }}\r\n", parts.join(",\t"));
        assert!(agrees(spaced.as_bytes()));
        assert_eq!(scan(spaced.as_bytes()).unwrap(), r);
    }

    #[test]
    fn other_shapes_go_to_serde() {
        let body = body();
        let cases = [
            body.replacen("\"seq\":3", "\"seq\":3,\"seq\":4", 1),
            body.replacen("\"seq\":3", "\"seq\":3,\"extra\":1", 1),
            body.replacen("\"seq\":3,", "", 1),
            body.replacen("\"seq\"", "\"s\\u0065q\"", 1),
            body.replacen("\"seq\":3", "\"seq\":3.0", 1),
            body.replacen("\"seq\":3", "\"seq\":-3", 1),
            body.replacen("\"seq\":3", "\"seq\":03", 1),
            body.replacen("\"done\":false", "\"done\":nul", 1),
            body.replacen("\"lease_id\":", "\"lease_id\":7,\"x\":", 1),
            format!("{body}{body}"),
            format!("[{body}]"),
            format!("{body},"),
            body[..body.len() - 1].to_string(),
            String::new(),
            "{}".into(),
        ];
        for c in &cases {
            assert_eq!(compare(c.as_bytes()), Scan::No, "took the scan: {c}");
        }
        // The escaped key is one serde reads: the fallback still reads the report.
        assert!(read(cases[3].as_bytes()).is_ok());
        assert!(read(cases[0].as_bytes()).is_err());
    }

    #[test]
    fn mutated_bodies_are_never_read_otherwise_than_by_serde() {
        let body = body().into_bytes();
        let mut state = 1u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        let bytes = b"\"\\{}[],: x0e-.";
        let (mut same, mut bad_snapshot) = (0, 0);
        for round in 0..4000 {
            let mut b = body.clone();
            match round % 3 {
                0 => b.truncate(next() % b.len()),
                1 => {
                    let at = next() % b.len();
                    b[at] = bytes[next() % bytes.len()];
                }
                _ => {
                    let at = next() % b.len();
                    b.insert(at, bytes[next() % bytes.len()]);
                }
            }
            match compare(&b) {
                Scan::No => {}
                Scan::Same => same += 1,
                Scan::BadSnapshot => bad_snapshot += 1,
            }
        }
        // Both outcomes of a scan were met, many times.
        assert!(same > 100 && bad_snapshot > 100, "{same} {bad_snapshot}");
    }
}
