//! What the Foxglove live view costs the loop, in a test binary of its
//! own: cargo runs the tests of one binary in parallel, and the other live
//! view tests' plants would load the machine under the measurement.

mod common;

use common::{check, qrm};

#[test]
fn the_live_view_with_a_viewer_costs_the_loop_nothing_measurable() {
    // `qrm bench loop --foxglove`: the same 1 kHz loop alone and with the
    // monitor serving a subscribed viewer. A VM steals whole periods now and
    // then, so a p99 is noisy (on an AMD VM with 3.5 % steal time the loop
    // alone gave 12-80 us in back-to-back runs, and ratios of 0.22-2.47x):
    // a real cost shows in every attempt (the live view's work in the
    // plant's step would cost it tens of times its p99).
    let mut ratios = Vec::new();
    for _ in 0..5 {
        let out = check(
            &qrm(&["bench", "loop", "--duration-s", "3", "--foxglove", "--json"]),
            "bench loop --foxglove",
        );
        let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
        let (alone, viewed) = (&v["loop"], &v["loop_with_foxglove_viewer"]);
        assert!(
            viewed["viewer_messages"]["/qrm/state"].as_u64().unwrap() > 100,
            "{viewed}"
        );
        assert!(
            viewed["viewer_messages"]["/qrm/latency"].as_u64().unwrap() > 10,
            "{viewed}"
        );
        let ratio = viewed["p99_ns"].as_f64().unwrap() / alone["p99_ns"].as_f64().unwrap();
        eprintln!(
            "loop p99 {} ns alone, {} ns with the live view and a viewer: {ratio:.2}x",
            alone["p99_ns"], viewed["p99_ns"]
        );
        ratios.push(ratio);
        if ratio <= 1.5 {
            return;
        }
    }
    panic!("the live view cost the loop's p99 more than 1.5x in every attempt: {ratios:?}");
}
