//! The Foxglove live view and the MCAP export, each checked by a reader
//! someone else wrote: `@foxglove/ws-protocol`'s client (Node) against
//! `qrm monitor --foxglove`, and the PyPI `mcap` reader against
//! `qrm export --mcap`; values equal to the run's trajectory.csv, bit for bit.

use crate::common;

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{check, instance, qrm, scratch, Proc, QRM};

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// target/node-foxglove with `@foxglove/ws-protocol` and `ws` from the npm
/// registry (`.ci/run` installs them), or why this machine cannot have it.
fn node_client() -> Result<PathBuf, &'static str> {
    if Command::new("node").arg("--version").output().is_err() {
        return Err("no `node` on this machine");
    }
    let dir = Path::new(QRM)
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("node-foxglove");
    if !dir.join("node_modules/@foxglove/ws-protocol").exists()
        || !dir.join("node_modules/ws").exists()
    {
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("package.json"),
            "{\"private\":true,\"type\":\"module\"}\n",
        )
        .unwrap();
        let ok = Command::new("npm")
            .args(["install", "--silent", "@foxglove/ws-protocol@0.8", "ws@8"])
            .current_dir(&dir)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            return Err("no `npm`, or `npm install @foxglove/ws-protocol ws` failed");
        }
    }
    std::fs::copy(
        repo().join("tests/foxglove/live_client.mjs"),
        dir.join("live_client.mjs"),
    )
    .unwrap();
    Ok(dir)
}

/// trajectory.csv as rows of (column -> text), by step.
fn trajectory(path: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .zip(l.split(','))
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

/// The state's columns (as trajectory.csv names them) and the chassis acceleration.
fn state_fields() -> Vec<&'static str> {
    mcap_field_names()["/qrm/state"].clone()
}

/// A hang guard: the monitor waits this long for the plant, and the run
/// lasts at most this long (it ends by a signal once the test is done).
const LIMIT_S: &str = "120";

fn monitor(inst: &str, port: u16) -> Proc {
    Proc::spawn(
        "monitor",
        &[
            "monitor",
            "--instance",
            inst,
            "--foxglove",
            &format!("127.0.0.1:{port}"),
            "--timeout-s",
            LIMIT_S,
        ],
    )
}

/// Messages of /qrm/state the viewer waits for, and the state rate it asks
/// for once it has half of them.
const STATE_MESSAGES: usize = 60;
const ASKED_HZ: &str = "25";

#[test]
fn a_foxglove_client_sees_every_channel_and_the_recorded_values() {
    let node_dir = match node_client() {
        Ok(d) => d,
        Err(why) => {
            return common::skip(
                "foxglove::a_foxglove_client_sees_every_channel_and_the_recorded_values",
                why,
            )
        }
    };
    let dir = scratch("foxglove-live");
    let inst = instance("fox");
    let record = dir.join("run");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        LIMIT_S,
        "--record",
        record.to_str().unwrap(),
    ]);
    let port = free_port();
    let mut mon = monitor(&inst, port);
    mon.wait_stderr(
        "over the Foxglove WebSocket protocol on",
        common::START_LIMIT,
    );
    // A client that sends garbage and one that never reads, beside the real one.
    let mut garbage = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    let _ = garbage.write_all(b"\x00\xffnot a websocket at all\r\n\r\n");
    let mut mute = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    let _ = mute.write_all(
        format!(
            "GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
             Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
        )
        .as_bytes(),
    );
    let mut viewer = Command::new("node");
    viewer
        .args(["live_client.mjs", &format!("ws://127.0.0.1:{port}")])
        .args([&STATE_MESSAGES.to_string(), ASKED_HZ])
        .current_dir(&node_dir);
    let out = Proc::start("node live_client.mjs", &mut viewer).finish(Duration::from_secs(180));
    let text = check(&out, "node live_client.mjs");
    let seen: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    // The viewer has what it waited for: the run ends.
    common::signal(plant.pid(), 15);
    let summary: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(60)), "plant")).unwrap();
    let mon_out = mon.finish(Duration::from_secs(60));
    let mon_err = String::from_utf8_lossy(&mon_out.stderr).to_string();
    assert!(mon_out.status.success(), "{mon_err}");
    assert!(mon_err.contains("a viewer connected"), "{mon_err}");
    assert!(
        mon_err.contains(&format!("a viewer set state_hz = {ASKED_HZ}")),
        "{mon_err}"
    );
    drop((garbage, mute));
    // The plant never noticed: it ran until stopped, every step recorded.
    assert_eq!(summary["end"]["reason"], "stopped", "{summary}");
    assert_eq!(summary["trajectory_rows"], summary["steps"], "{summary}");
    // Every channel advertised, JSON with a JSON schema.
    let advertised = seen["advertised"].as_array().unwrap();
    let mut topics: Vec<&str> = advertised
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    topics.sort();
    assert_eq!(
        topics,
        [
            "/qrm/flags",
            "/qrm/inputs",
            "/qrm/latency",
            "/qrm/state",
            "/qrm/tire"
        ]
    );
    for c in advertised {
        assert_eq!(c["encoding"], "json", "{c}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
        assert!(c["schema"]["properties"]["t_s"].is_object(), "{c}");
    }
    let state = advertised
        .iter()
        .find(|c| c["topic"] == "/qrm/state")
        .unwrap();
    for f in state_fields() {
        assert!(
            state["schema"]["properties"][f].is_object(),
            "{f} in {state}"
        );
    }
    // Messages on every channel it subscribed to.
    for c in advertised {
        let topic = c["topic"].as_str().unwrap();
        assert!(
            seen["counts"][topic].as_u64().unwrap_or(0) >= 1,
            "no message on {topic}: {}",
            seen["counts"]
        );
    }
    // The rate it asked for, answered to its request.
    let answered = seen["parameters"].as_array().unwrap();
    assert!(
        answered.iter().any(|p| p["id"] == "rate"
            && p["parameters"][0]["name"] == "state_hz"
            && p["parameters"][0]["value"].as_f64() == ASKED_HZ.parse().ok()),
        "{answered:?}"
    );
    // The shipped layout plots fields the server advertises.
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo().join("config/foxglove/qrm.json")).unwrap(),
    )
    .unwrap();
    let mut plotted = 0;
    for panel in layout["configById"].as_object().unwrap().values() {
        let paths = panel["paths"].as_array().cloned().unwrap_or_default();
        let topic_paths = paths
            .iter()
            .map(|p| p["value"].as_str().unwrap().to_string())
            .chain(panel["topicPath"].as_str().map(|t| format!("{t}.")));
        for path in topic_paths {
            let (topic, field) = path.split_once('.').unwrap();
            let c = advertised
                .iter()
                .find(|c| c["topic"] == topic)
                .unwrap_or_else(|| panic!("the layout's {topic} is not advertised"));
            // Every step of the path, down to a leaf with its own type (a
            // viewer types a field from the schema alone).
            let mut at = &c["schema"];
            for name in field.split('.').filter(|n| !n.is_empty()) {
                at = &at["properties"][name];
                assert!(
                    at.is_object() && at["type"].is_string(),
                    "the layout plots {path}, not typed in {topic}'s schema"
                );
            }
            plotted += 1;
        }
    }
    assert!(plotted >= 8, "{plotted} paths in the layout");
    // The state is the recorded one, bit for bit. (The sample's outputs and
    // inputs are those at the end of the step before, as a controller sees
    // them; the trajectory row's are those applied from t_k: they differ
    // where the torque changed, by the protocol's definition.)
    let rows = trajectory(&record.join("trajectory.csv"));
    let messages = seen["state"].as_array().unwrap();
    assert!(messages.len() >= STATE_MESSAGES);
    let mut steps = Vec::new();
    for m in messages {
        let v: serde_json::Value = serde_json::from_str(m.as_str().unwrap()).unwrap();
        let step = v["step"].as_u64().unwrap();
        steps.push(step);
        let row = &rows[step as usize];
        for f in qrm_plant::state::STATE_COLUMNS {
            let recorded: f64 = row[f].parse().unwrap();
            assert_eq!(
                v[f].as_f64().unwrap().to_bits(),
                recorded.to_bits(),
                "step {step} {f}: live {} recorded {}",
                v[f],
                row[f]
            );
        }
    }
    // Each message a newer sample than the one before (the newest, never
    // one twice); how many steps apart is the machine's pace.
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
}

#[test]
fn a_port_in_use_is_refused_by_name_and_the_plant_runs_on() {
    let dir = scratch("foxglove-busy");
    let inst = instance("foxbusy");
    let plant = common::demo_plant(&[
        "--instance",
        &inst,
        "--duration-s",
        LIMIT_S,
        "--record",
        dir.join("run").to_str().unwrap(),
    ]);
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let out = monitor(&inst, port).finish(Duration::from_secs(180));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("cannot serve on 127.0.0.1:{port}")),
        "{err}"
    );
    common::signal(plant.pid(), 15);
    let v: serde_json::Value =
        serde_json::from_str(&check(&plant.finish(Duration::from_secs(60)), "plant")).unwrap();
    assert_eq!(v["end"]["reason"], "stopped", "{v}");
    assert_eq!(v["trajectory_rows"], v["steps"], "{v}");
    let bad = qrm(&["monitor", "--instance", &inst, "--foxglove", "nowhere"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--foxglove `nowhere`"));
}

/// The venv's python with the PyPI `mcap` reader, or why there is none.
fn python_with_mcap() -> Result<PathBuf, &'static str> {
    let py = std::env::var("QRM_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            Path::new(QRM)
                .parent()
                .unwrap()
                .parent()
                .unwrap()
                .join("qrm-py-venv/bin/python")
        });
    if !py.exists() {
        return Err("no python venv (set QRM_PYTHON, or run `bash .ci/run`)");
    }
    let has = |py: &Path| {
        Command::new(py)
            .args(["-c", "import mcap"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !has(&py) {
        let ok = Command::new(&py)
            .args(["-m", "pip", "install", "-q", "mcap"])
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            return Err("`pip install mcap` failed in the python venv");
        }
    }
    Ok(py)
}

/// The per-step topics of the MCAP export and the table's columns each carries.
fn mcap_columns() -> BTreeMap<&'static str, Vec<qrm_plant::columns::Column>> {
    use qrm_plant::columns::{INPUTS, OUTPUTS, STATE};
    let mut state = STATE.to_vec();
    state.push(OUTPUTS[2]);
    [
        ("/qrm/state", state),
        ("/qrm/inputs", INPUTS.to_vec()),
        ("/qrm/tire", OUTPUTS[..2].to_vec()),
    ]
    .into()
}

/// [`mcap_columns`]' names, for the reader.
fn mcap_field_names() -> BTreeMap<&'static str, Vec<&'static str>> {
    mcap_columns()
        .into_iter()
        .map(|(topic, columns)| (topic, columns.iter().map(|c| c.name).collect()))
        .collect()
}

const READ_MCAP: &str = r#"
import csv, json, random, sys
from mcap.reader import make_reader
path, traj = sys.argv[1], sys.argv[2]
rows = list(csv.DictReader(open(traj)))
with open(path, "rb") as f:
    r = make_reader(f)
    s = r.get_summary()
    counts = {c.topic: s.statistics.channel_message_counts[c.id] for c in s.channels.values()}
    schemas = {c.topic: (c.message_encoding, s.schemas[c.schema_id].encoding) for c in s.channels.values()}
    print("counts", json.dumps(counts, sort_keys=True))
    print("encodings", json.dumps(schemas, sort_keys=True))
    pick = set(random.Random(7).sample(range(len(rows)), 100))
    checked = 0
    fields = json.loads(sys.argv[3])
    for c in s.channels.values():
        if c.topic in fields:
            props = json.loads(s.schemas[c.schema_id].data)["properties"]
            about = {k: props[k]["description"] for k in fields[c.topic]}
            print("schema", c.topic, json.dumps(about, sort_keys=True, separators=(",", ":")))
    for schema, channel, message in r.iter_messages(topics=list(fields)):
        m = json.loads(message.data)
        if m["step"] not in pick:
            continue
        row = rows[m["step"]]
        for k in fields[channel.topic]:
            if m[k] != float(row[k]):
                sys.exit(f"step {m['step']} {k}: mcap {m[k]!r} csv {row[k]}")
        if message.log_time != m["step"] * 1000000:
            sys.exit(f"log time {message.log_time} at step {m['step']}")
        checked += 1
    print("checked", checked)
    print("attachments", sorted(a.name for a in r.iter_attachments()))
    print("metadata", [(m.name, m.metadata["steps"]) for m in r.iter_metadata()])
"#;

#[test]
fn the_mcap_export_reads_back_with_the_trajectory_bits() {
    let py = match python_with_mcap() {
        Ok(py) => py,
        Err(why) => {
            return common::skip(
                "foxglove::the_mcap_export_reads_back_with_the_trajectory_bits",
                why,
            )
        }
    };
    let dir = scratch("mcap");
    let (run, _) = common::lockstep_run("mcap", "config/scenarios/demo.toml", &["skyhook"], &dir);
    let file = dir.join("run.mcap");
    let out = check(
        &qrm(&[
            "export",
            run.to_str().unwrap(),
            "--mcap",
            file.to_str().unwrap(),
        ]),
        "export --mcap",
    );
    assert!(out.contains("/qrm/state 5000"), "{out}");
    let read = Command::new(&py)
        .args(["-c", READ_MCAP])
        .arg(&file)
        .arg(run.join("trajectory.csv"))
        .arg(serde_json::to_string(&mcap_field_names()).unwrap())
        .output()
        .unwrap();
    let text = check(&read, "python mcap reader");
    for (topic, columns) in mcap_columns() {
        // The channels describe each field as the table does, the unit in brackets.
        let described: serde_json::Map<String, serde_json::Value> = columns
            .iter()
            .map(|c| {
                let about = format!("{} [{}]", c.doc, c.unit.replace('^', ""));
                (c.name.to_string(), about.into())
            })
            .collect();
        let line = format!("schema {topic} {}", serde_json::Value::Object(described));
        assert!(text.lines().any(|l| l == line), "{line}\n{text}");
    }
    assert!(
        text.contains(r#"counts {"/qrm/flags": 5000, "/qrm/inputs": 5000, "/qrm/latency": 50, "/qrm/state": 5000, "/qrm/tire": 5000}"#),
        "{text}"
    );
    assert!(
        text.contains(r#""/qrm/state": ["json", "jsonschema"]"#),
        "{text}"
    );
    assert!(text.contains("checked 300"), "{text}");
    assert!(
        text.contains("'rover.toml'")
            && text.contains("'summary.json'")
            && text.contains("'scenario.toml'"),
        "{text}"
    );
    assert!(text.contains("[('qrm.run', '5000')]"), "{text}");
    // An output that is not a regular file is refused, untouched.
    let bad = qrm(&["export", run.to_str().unwrap(), "--mcap", "/dev/null"]);
    assert_eq!(bad.status.code(), Some(2));
}
