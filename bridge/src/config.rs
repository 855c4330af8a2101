//! `config/plant.toml`: how the plant service runs. Flags override it.
//! Unknown keys are errors; every value is range-checked with its field named.

use std::path::{Path, PathBuf};

use qrm_plant::FieldError;
use serde::{Deserialize, Serialize};

use crate::pacing::{OverrunPolicy, WaitStrategy};
use crate::safety::{Limits, Watchdog};
use crate::words::{Mode, Source};

/// The `[realtime]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// `sleep`, `spin` or `hybrid`.
    #[serde(default)]
    pub wait: WaitKind,
    /// Hybrid: spin this long before each deadline \[us\].
    #[serde(default = "default_margin")]
    pub hybrid_margin_us: f64,
    /// What to do with a step that starts after the next deadline.
    #[serde(default)]
    pub overrun: OverrunPolicy,
    /// Steps at the start whose overruns never halt.
    #[serde(default = "default_grace")]
    pub grace_steps: u64,
    /// Delay from start-up to the first deadline \[ms\].
    #[serde(default = "default_start_delay")]
    pub start_delay_ms: f64,
    /// SCHED_FIFO priority 1..=99; 0 keeps the normal scheduler.
    #[serde(default)]
    pub priority: u8,
    /// CPUs to pin the plant to; empty: any.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Lock all pages in memory.
    #[serde(default)]
    pub mlock: bool,
}

fn default_margin() -> f64 {
    100.0
}
fn default_grace() -> u64 {
    200
}
fn default_start_delay() -> f64 {
    10.0
}
fn default_instance() -> String {
    "default".into()
}
fn default_lockstep_timeout() -> f64 {
    2000.0
}
fn default_connect_timeout() -> f64 {
    10.0
}
fn default_stats_interval() -> f64 {
    100.0
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            wait: WaitKind::default(),
            hybrid_margin_us: default_margin(),
            overrun: OverrunPolicy::default(),
            grace_steps: default_grace(),
            start_delay_ms: default_start_delay(),
            priority: 0,
            cpus: Vec::new(),
            mlock: false,
        }
    }
}

/// `plant.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// Instance name: services live under `qrm/<instance>/`.
    #[serde(default = "default_instance")]
    pub instance: String,
    /// `realtime` or `lockstep`.
    #[serde(default = "default_mode")]
    pub mode: Mode,
    /// Step rate \[Hz\]; the scenario's dt_s when absent.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// Run length \[s\]; the scenario's when absent.
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// Road input source.
    #[serde(default = "default_source")]
    pub road: Source,
    /// Damper torque source.
    #[serde(default = "default_source")]
    pub damper: Source,
    /// Lockstep: longest wait for an answer \[ms\].
    #[serde(default = "default_lockstep_timeout")]
    pub lockstep_timeout_ms: f64,
    /// Longest wait for external sources to connect before the first step \[s\].
    #[serde(default = "default_connect_timeout")]
    pub connect_timeout_s: f64,
    /// `stats` snapshot interval \[ms\].
    #[serde(default = "default_stats_interval")]
    pub stats_interval_ms: f64,
    /// Realtime settings.
    #[serde(default)]
    pub realtime: RealtimeConfig,
    /// Command limits, timeouts and fallbacks per source.
    #[serde(default)]
    pub limits: Limits,
    /// State limits that trip the e-stop.
    #[serde(default)]
    pub watchdog: Watchdog,
    /// Lockstep: injected command delays \[steps\] (`delay_steps = 3` or
    /// `[delay_steps] damper = 2, road = 1`); the scenario's when absent.
    #[serde(default)]
    pub delay_steps: Option<qrm_plant::DelaySteps>,
}

fn default_mode() -> Mode {
    Mode::Realtime
}
fn default_source() -> Source {
    Source::Internal
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            instance: default_instance(),
            mode: default_mode(),
            rate_hz: None,
            duration_s: None,
            road: Source::Internal,
            damper: Source::Internal,
            lockstep_timeout_ms: default_lockstep_timeout(),
            connect_timeout_s: default_connect_timeout(),
            stats_interval_ms: default_stats_interval(),
            realtime: RealtimeConfig::default(),
            limits: Limits::default(),
            watchdog: Watchdog::default(),
            delay_steps: None,
        }
    }
}

/// Why `plant.toml` was refused.
#[derive(Debug, thiserror::Error)]
pub enum PlantConfigError {
    /// The file could not be read.
    #[error("PlantConfigError::Io: {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Malformed TOML, or an unknown key.
    #[error("PlantConfigError::Parse: {}: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML error with its line.
        source: Box<toml::de::Error>,
    },
    /// A value out of range.
    #[error("PlantConfigError::Invalid: {}: {source}", path.display())]
    Invalid {
        /// The file (or `flags`).
        path: PathBuf,
        /// Which field and the allowed range.
        source: FieldError,
    },
}

impl PlantConfig {
    /// Reads and validates a plant config.
    pub fn load(path: &Path) -> Result<PlantConfig, PlantConfigError> {
        let text = qrm_plant::input_file::read_text(path, qrm_plant::input_file::MAX_TEXT_BYTES)
            .map_err(|source| PlantConfigError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        let cfg: PlantConfig = toml::from_str(&text).map_err(|e| PlantConfigError::Parse {
            path: path.to_path_buf(),
            source: Box::new(e),
        })?;
        cfg.validate().map_err(|source| PlantConfigError::Invalid {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(cfg)
    }

    /// The delays a run applies given `wanted` (this file's, a flag's or
    /// the scenario's): only in lockstep, never on the scenario's own road.
    pub fn delay_in_force(
        &self,
        wanted: qrm_plant::DelaySteps,
    ) -> Result<qrm_plant::DelaySteps, FieldError> {
        if wanted.any() && self.mode != Mode::Lockstep {
            return Err(FieldError::text(
                "delay_steps",
                wanted.to_string(),
                "0 in realtime (its delay is the real one); injected delays need lockstep mode",
            ));
        }
        wanted.resolve(self.road == Source::Internal)
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.mode == Mode::Offline {
            return Err(FieldError::text(
                "mode",
                "offline",
                "realtime or lockstep (offline runs are `qrm simulate`)",
            ));
        }
        qrm_protocol::ports::ServiceNames::new(&self.instance).map_err(|_| {
            FieldError::text("instance", &self.instance, "1 to 64 of A-Z a-z 0-9 _ -")
        })?;
        if let Some(r) = self.rate_hz {
            rate_to_dt_ns(r)?;
        }
        if let Some(d) = self.delay_steps {
            self.delay_in_force(d)?;
        }
        if let Some(d) = self.duration_s {
            if !(d.is_finite() && d > 0.0 && d <= 1e6) {
                return Err(FieldError::new("duration_s", d, "in (0, 1e6] s"));
            }
        }
        let ms = |f: &str, v: f64, lo: f64, hi: f64| {
            qrm_plant::error::in_range(f, v, lo, hi).map(|_| ())
        };
        ms(
            "lockstep_timeout_ms",
            self.lockstep_timeout_ms,
            0.001,
            3.6e6,
        )?;
        ms("connect_timeout_s", self.connect_timeout_s, 0.0, 3600.0)?;
        ms("stats_interval_ms", self.stats_interval_ms, 1.0, 60_000.0)?;
        let rt = &self.realtime;
        ms("realtime.hybrid_margin_us", rt.hybrid_margin_us, 0.0, 1e6)?;
        ms("realtime.start_delay_ms", rt.start_delay_ms, 0.0, 60_000.0)?;
        if rt.priority > 99 {
            return Err(FieldError::new(
                "realtime.priority",
                rt.priority as f64,
                "0 (off) or 1..=99",
            ));
        }
        let online = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(&c) = rt.cpus.iter().find(|&&c| c >= online) {
            return Err(FieldError::new(
                "realtime.cpus",
                c as f64,
                format!(
                    "CPU numbers in [0, {}] (this machine has {online})",
                    online - 1
                ),
            ));
        }
        match rt.overrun {
            OverrunPolicy::CatchUp { max_burst } if max_burst > 1_000_000 => {
                return Err(FieldError::new(
                    "realtime.overrun.max_burst",
                    max_burst as f64,
                    "<= 1000000",
                ))
            }
            OverrunPolicy::Halt { consecutive: 0 } => {
                return Err(FieldError::new("realtime.overrun.consecutive", 0.0, ">= 1"))
            }
            _ => {}
        }
        self.limits.validate()?;
        self.watchdog.validate()
    }

    /// The wait strategy with its margin.
    pub fn wait_strategy(&self) -> WaitStrategy {
        match self.realtime.wait {
            WaitKind::Sleep => WaitStrategy::Sleep,
            WaitKind::Spin => WaitStrategy::Spin,
            WaitKind::Hybrid => WaitStrategy::Hybrid {
                margin_ns: (self.realtime.hybrid_margin_us * 1000.0).round() as u64,
            },
        }
    }
}

/// How the realtime loop waits, as `realtime.wait` names it (the hybrid
/// margin is a key of its own).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitKind {
    /// Sleep to the deadline.
    Sleep,
    /// Spin to the deadline.
    Spin,
    /// Sleep, then spin the margin.
    #[default]
    Hybrid,
}

/// By hand, so that a wrong name is refused with the key it is under.
impl<'de> Deserialize<'de> for WaitKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<WaitKind, D::Error> {
        let name = String::deserialize(d)?;
        match name.as_str() {
            "sleep" => Ok(WaitKind::Sleep),
            "spin" => Ok(WaitKind::Spin),
            "hybrid" => Ok(WaitKind::Hybrid),
            other => Err(serde::de::Error::custom(FieldError::text(
                "realtime.wait",
                other,
                "one of sleep, spin, hybrid",
            ))),
        }
    }
}

/// The step for a rate: 1e9 / rate_hz, which must be whole nanoseconds.
pub fn rate_to_dt_ns(rate_hz: f64) -> Result<u64, FieldError> {
    if !(rate_hz.is_finite() && (10.0..=1_000_000.0).contains(&rate_hz)) {
        return Err(FieldError::new("rate_hz", rate_hz, "in [10, 1000000] Hz"));
    }
    let ns = 1e9 / rate_hz;
    if (ns - ns.round()).abs() > 1e-6 {
        return Err(FieldError::new(
            "rate_hz",
            rate_hz,
            "a rate whose period 1e9/rate_hz is a whole number of ns",
        ));
    }
    Ok(ns.round() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_plant_toml_is_valid() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/plant.toml");
        let cfg = PlantConfig::load(&p).unwrap();
        assert_eq!(cfg.mode, Mode::Realtime);
    }

    #[test]
    fn the_built_in_interlocks_are_the_shipped_ones() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/plant.toml");
        let shipped = PlantConfig::load(&p).unwrap();
        let built_in = PlantConfig::default();
        // Whole: `qrm plant` without --config runs on the built-in ones.
        assert_eq!(built_in, shipped);
        // A file that names none of them keeps them all.
        let partial: PlantConfig = toml::from_str("[limits.damper]\ntimeout_ms = 50.0\n").unwrap();
        assert_eq!(partial.limits.damper.timeout_ms, Some(50.0));
        assert_eq!(
            partial.limits.damper.torque_nm,
            built_in.limits.damper.torque_nm
        );
        assert_eq!(partial.limits.road, built_in.limits.road);
        assert_eq!(partial.watchdog, built_in.watchdog);
    }

    #[test]
    fn cpus_the_machine_lacks_are_refused() {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        let mut c = PlantConfig::default();
        c.realtime.cpus = vec![0, n];
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("realtime.cpus") && e.contains(&format!("[0, {}]", n - 1)),
            "{e}"
        );
        c.realtime.cpus = vec![n - 1];
        c.validate().unwrap();
    }

    #[test]
    fn an_interlock_is_turned_off_only_by_name() {
        let c: PlantConfig = toml::from_str(
            "[limits.damper]\ntorque_nm = \"off\"\ntimeout_ms = \"off\"\n[watchdog]\nmax_abs_z_m = \"off\"\n",
        )
        .unwrap();
        assert_eq!(c.limits.damper.torque_nm, None);
        assert_eq!(c.limits.damper.timeout_ms, None);
        assert_eq!(c.watchdog.max_abs_z_m, None);
        assert_eq!(c.watchdog.max_abs_beta_rad, Some(1.0));
        let json = serde_json::to_value(c.limits).unwrap();
        assert_eq!(json["damper"]["torque_nm"], "off");
        for (text, needle) in [
            ("[limits.damper]\ntorque_nm = \"none\"", "\"off\""),
            (
                "[limits.road]\nstroke_m = { limit = 0.1, policy = \"bounce\" }",
                "bounce",
            ),
            ("[watchdog]\nmax_abs_z_m = \"no\"", "max_abs_z_m"),
        ] {
            let e = toml::from_str::<PlantConfig>(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn bad_values_name_the_field() {
        let cases = [
            ("rate_hz = 3.0", "rate_hz"),
            ("rate_hz = 3000.0", "whole number of ns"),
            ("mode = \"fast\"", "mode"),
            ("[realtime]\nwait = \"nap\"", "realtime.wait"),
            ("[realtime]\npriority = 120", "realtime.priority"),
            (
                "[realtime.overrun]\nkind = \"halt\"\nconsecutive = 0",
                "realtime.overrun.consecutive",
            ),
            ("instance = \"a/b\"", "instance"),
            ("bogus = 1", "bogus"),
        ];
        for (text, needle) in cases {
            let r: Result<PlantConfig, _> = toml::from_str(text);
            let msg = match r {
                Err(e) => e.to_string(),
                Ok(c) => c.validate().unwrap_err().to_string(),
            };
            assert!(msg.contains(needle), "{text}: {msg}");
        }
        assert_eq!(rate_to_dt_ns(1000.0).unwrap(), 1_000_000);
        assert_eq!(rate_to_dt_ns(10_000.0).unwrap(), 100_000);
    }
}
