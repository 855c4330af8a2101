//! What the command limits did in a run, as one line (`qrm simulate`).

use qrm_bridge::safety::Limits;
use qrm_bridge::step_loop::RunCounts;

/// The limits the internal sources passed, and how often each acted
/// (`no_limits`: there were none).
pub fn limits_line(limits: &Limits, no_limits: bool, counts: &RunCounts) -> String {
    if no_limits {
        return "limits: none (--no-limits)".into();
    }
    let acted = |name: &str, n: &[(&str, u64)]| {
        let parts: Vec<String> = n
            .iter()
            .filter(|(_, k)| *k > 0)
            .map(|(what, k)| format!("{what} {k}"))
            .collect();
        (!parts.is_empty()).then(|| format!("{name}: {}", parts.join(", ")))
    };
    let (r, d) = (&counts.road, &counts.damper);
    let road = acted(
        "road",
        &[
            ("stroke", r.amplitude_clamped + r.amplitude_rejected),
            ("velocity", r.rate_clamped + r.rate_rejected),
            (
                "acceleration",
                r.acceleration_clamped + r.acceleration_rejected,
            ),
        ],
    );
    let damper = acted(
        "damper",
        &[
            ("torque", d.amplitude_clamped + d.amplitude_rejected),
            ("torque rate", d.rate_clamped + d.rate_rejected),
        ],
    );
    let acted: Vec<String> = road.into_iter().chain(damper).collect();
    format!(
        "limits: {}; {}",
        limits.describe_commands(),
        if acted.is_empty() {
            "none acted".into()
        } else {
            format!("steps limited: {}", acted.join("; "))
        }
    )
}
