//! The tunable parameters: names, units and what each acts on.

/// What a tunable acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Knob {
    /// A rover parameter, by its `rover.toml` key.
    Rover(&'static str),
    /// The internal skyhook's c_sky.
    SkyhookGain,
    /// The internal skyhook's torque saturation.
    SkyhookMaxTorque,
    /// The internal constant controller's torque.
    ConstantTorque,
    /// The internal road's amplitude scale.
    RoadScale,
    /// `limits.road.stroke_m`.
    RoadStroke,
    /// `limits.road.velocity_m_s`.
    RoadVelocity,
    /// `limits.road.acceleration_m_s2`.
    RoadAcceleration,
    /// `limits.road.timeout_ms`.
    RoadTimeout,
    /// `limits.damper.torque_nm`.
    DamperTorque,
    /// `limits.damper.torque_rate_nm_s`.
    DamperTorqueRate,
    /// `limits.damper.timeout_ms`.
    DamperTimeout,
    /// `watchdog.max_abs_beta_rad`.
    WatchdogBeta,
    /// `watchdog.max_abs_z_m`.
    WatchdogZ,
}

impl Knob {
    /// A safety limit: tighter only while running, unless looser ones are allowed.
    pub fn is_limit(self) -> bool {
        !matches!(
            self,
            Knob::Rover(_)
                | Knob::SkyhookGain
                | Knob::SkyhookMaxTorque
                | Knob::ConstantTorque
                | Knob::RoadScale
        )
    }
}

/// One tunable parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tunable {
    /// Canonical name: the key of the file it is configured in (`rover.toml`,
    /// the scenario's `[controller]`, `plant.toml`'s `[limits]` and `[watchdog]`).
    pub name: &'static str,
    /// A short alias (`c_s`), or "".
    pub alias: &'static str,
    /// SI unit (`1` for a factor).
    pub unit: &'static str,
    /// What it acts on.
    pub knob: Knob,
}

const fn t(name: &'static str, alias: &'static str, unit: &'static str, knob: Knob) -> Tunable {
    Tunable {
        name,
        alias,
        unit,
        knob,
    }
}

/// Every tunable parameter, in the order `qrm get` and LIST give them.
pub const TUNABLES: [Tunable; 20] = [
    t("c_s_nm_rad", "c_s", "N m/rad", Knob::Rover("c_s_nm_rad")),
    t(
        "d_s_nm_s_rad",
        "d_s",
        "N m s/rad",
        Knob::Rover("d_s_nm_s_rad"),
    ),
    t("t_s0_nm", "t_s0", "N m", Knob::Rover("t_s0_nm")),
    t("c_x_n_m", "c_x", "N/m", Knob::Rover("c_x_n_m")),
    t("d_x_n_s_m", "d_x", "N s/m", Knob::Rover("d_x_n_s_m")),
    t("c_z_n_m", "c_z", "N/m", Knob::Rover("c_z_n_m")),
    t("mu", "", "1", Knob::Rover("mu")),
    t(
        "controller.c_sky_n_s_m",
        "c_sky",
        "N s/m",
        Knob::SkyhookGain,
    ),
    t(
        "controller.max_torque_nm",
        "",
        "N m",
        Knob::SkyhookMaxTorque,
    ),
    t("controller.torque_nm", "", "N m", Knob::ConstantTorque),
    t("road.scale", "road_scale", "1", Knob::RoadScale),
    t("limits.road.stroke_m", "", "m", Knob::RoadStroke),
    t("limits.road.velocity_m_s", "", "m/s", Knob::RoadVelocity),
    t(
        "limits.road.acceleration_m_s2",
        "",
        "m/s2",
        Knob::RoadAcceleration,
    ),
    t("limits.road.timeout_ms", "", "ms", Knob::RoadTimeout),
    t("limits.damper.torque_nm", "", "N m", Knob::DamperTorque),
    t(
        "limits.damper.torque_rate_nm_s",
        "",
        "N m/s",
        Knob::DamperTorqueRate,
    ),
    t("limits.damper.timeout_ms", "", "ms", Knob::DamperTimeout),
    t("watchdog.max_abs_beta_rad", "", "rad", Knob::WatchdogBeta),
    t("watchdog.max_abs_z_m", "", "m", Knob::WatchdogZ),
];

/// Known names that cannot change while running, and why.
const FIXED: [(&[&str], &str); 4] = [
    (
        &[
            "g_m_s2",
            "s_m",
            "a_m",
            "b_m",
            "h_m",
            "r0_m",
            "m_c_kg",
            "m_k_kg",
            "m_w_kg",
            "theta_k_kg_m2",
            "theta_w_kg_m2",
        ],
        "sets the rover's geometry, masses or inertias, from which the run started at its \
         static equilibrium: restart the plant with another rover file",
    ),
    (
        &[
            "dt_s",
            "rate_hz",
            "duration_s",
            "mode",
            "integrator",
            "inputs",
            "delay_steps",
            "road",
            "damper",
        ],
        "is a setting of the run itself: restart the plant",
    ),
    (
        &["limits.road.fallback"],
        "is chosen at start (the fallback must be known before any timeout): restart the plant",
    ),
    (
        &[
            "controller.kind",
            "road.kind",
            "road.speed_m_s",
            "road.class",
            "road.seed",
        ],
        "chooses the internal controller or road itself: restart the plant with another scenario",
    ),
];

/// The tunable behind `name` (canonical or alias); otherwise why not.
pub fn lookup(name: &str) -> Result<&'static Tunable, super::refusal::Refusal> {
    if let Some(t) = TUNABLES
        .iter()
        .find(|t| t.name == name || (!t.alias.is_empty() && t.alias == name))
    {
        return Ok(t);
    }
    if let Some((_, why)) = FIXED.iter().find(|(names, _)| names.contains(&name)) {
        return Err(super::refusal::Refusal::NotTunable {
            name: name.to_string(),
            why: (*why).to_string(),
        });
    }
    Err(super::refusal::Refusal::UnknownName {
        name: name.to_string(),
    })
}
