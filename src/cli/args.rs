//! Every command and flag of `qrm`, each defined once with its doc.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use qrm_plant::study::StudyKind;
use qrm_plant::{InputSampling, IntegratorKind};

/// qrm-hil: a hardware-in-the-loop plant for the quarter rover model with
/// trailing-arm suspension on a hydro-pulse rig.
#[derive(Debug, Parser)]
#[command(name = "qrm", version, about, long_about = None)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub command: Command,
    /// iceoryx2 configuration file (its root folder and prefix); default: the
    /// built-in configuration, never a file found in the working directory.
    /// Every process of one setup must use the same one; child processes
    /// (`qrm demo`, benches) inherit it.
    #[arg(long, global = true, value_name = "FILE", env = "QRM_IOX_CONFIG")]
    pub iox_config: Option<PathBuf>,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Static equilibrium and linear modes of the rover.
    Equilibrium(EquilibriumArgs),
    /// Run a scenario offline and write its trajectory CSV.
    Simulate(SimulateArgs),
    /// The paper's parametric studies and the latency study: tables, plots and findings.
    #[command(subcommand)]
    Study(StudyCommand),
    /// The hard-rate plant service over iceoryx2 shared memory.
    Plant(Box<PlantArgs>),
    /// An external damper controller answering the plant's samples.
    Control(ControlArgs),
    /// The emulated hydro-pulse rig: plays a road as plate commands.
    Rig(RigArgs),
    /// Trip a running plant's e-stop (obeyed from any publisher); exits 0
    /// once the plant confirms it.
    Estop(EstopArgs),
    /// Plant, rig and skyhook controller as three processes for a few seconds.
    Demo(DemoArgs),
    /// Re-run a recorded run offline and check its trajectory bit for bit.
    Replay(ReplayArgs),
    /// Make a run folder's CSVs and histograms from its flight log (steps.qlog),
    /// e.g. after the plant was killed.
    Export(ExportArgs),
    /// What a recorded realtime run's latency cost: the run beside its zero-delay and its
    /// delay-profile lockstep resimulations, ride metrics side by side.
    Report(ReportArgs),
    /// A live view of a plant's stats: rate, overruns, faults, percentiles.
    Monitor(MonitorArgs),
    /// Change parameters of a running plant (live tuning); each change is
    /// acknowledged with the step it acts from, or refused with the reason.
    Set(SetArgs),
    /// The current values of a running plant's tunable parameters.
    Get(GetArgs),
    /// Across hosts: bridge one instance's services between this host's
    /// iceoryx2 and Zenoh (iceoryx2's link tunnel), for a plant and its
    /// clients on different machines. Needs a build with `--features zenoh`.
    Link(LinkArgs),
    /// Benchmarks: the control loop against raw transports.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// FMI: the plant, or a shipped controller, as an FMI 2.0 / 3.0
    /// co-simulation FMU for tools that import FMUs (docs/fmi.md).
    #[command(subcommand)]
    Fmu(FmuCommand),
}

/// `qrm fmu`.
#[derive(Debug, Subcommand)]
pub enum FmuCommand {
    /// Write a co-simulation FMU: the plant stepped as `qrm simulate --inputs
    /// sampled` steps it (plate and torque as inputs, or a scenario's road baked
    /// in), or the skyhook controller. Its trajectory equals the plant's bit for bit.
    Export(FmuExportArgs),
}

/// The model an FMU holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FmuModel {
    /// The quarter rover on the rig: inputs u_m, u_dot_m_s (none with
    /// --scenario), t_a_nm; outputs the state, forces and accelerations.
    Plant,
    /// The skyhook damper (docs/model.md §11): inputs z_dot_m_s, beta_rad; output t_a_nm.
    Skyhook,
    /// The skyhook with parameters fault and fault_at_step that make doStep
    /// fail (Error, Discard, a hang, an abort): for testing an FMU host.
    Fault,
}

/// `qrm fmu export`.
#[derive(Debug, Args)]
pub struct FmuExportArgs {
    /// The FMU file to write (refused if it exists, unless --overwrite).
    #[arg(long, value_name = "FILE.fmu")]
    pub out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    pub overwrite: bool,
    /// The FMI version: 2 (binaries/linux64) or 3 (binaries/x86_64-linux).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub fmi: u8,
    /// The model.
    #[arg(long, value_enum, default_value = "plant")]
    pub model: FmuModel,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Plant: bake this scenario's road in (ISO 8608 phases, drive files
    /// included); the FMU then has no plate inputs, plays the road and
    /// starts as the scenario does. Its dt_s and duration_s are the defaults.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Plant with plate inputs: start where this scenario starts (the start
    /// values initial_u_m, initial_u_dot_m_s of its road at t = 0, and
    /// initial_torque_nm of a constant controller) and take its dt_s,
    /// integrator and duration_s as defaults, so that the FMU driven by the
    /// scenario's plate and torque sequence equals `qrm simulate` of it. A
    /// --start or flag given as well wins.
    #[arg(long, value_name = "FILE", conflicts_with = "scenario")]
    pub start_as: Option<PathBuf>,
    /// Plant with --scenario: how the baked road is sampled (exact or
    /// sampled); default: the scenario's.
    #[arg(long, value_parser = parse_inputs)]
    pub inputs: Option<InputSampling>,
    /// Plant: the internal step's default [s] (parameter dt_s); default: the
    /// scenario's, else 0.001. Every doStep must be a whole number of them.
    #[arg(long)]
    pub dt_s: Option<f64>,
    /// Plant: the integrator's default (parameter integrator): rk4, heun or
    /// semi_implicit_euler; default: the scenario's, else rk4.
    #[arg(long, value_parser = parse_integrator)]
    pub integrator: Option<IntegratorKind>,
    /// The default experiment's length [s]; default: the scenario's, else 10.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Skyhook and fault: the damping's default [N s/m], in [0, 1e6].
    #[arg(long, default_value_t = 2000.0)]
    pub c_sky_n_s_m: f64,
    /// Skyhook and fault: the torque limit's default [N m], in (0, 1e6]; none when absent.
    #[arg(long)]
    pub max_torque_nm: Option<f64>,
    /// A variable's start value, NAME=VALUE (repeatable), e.g. c_s_nm_rad=12000
    /// or fault=1; checked against the variable's range.
    #[arg(long = "start", value_name = "NAME=VALUE")]
    pub starts: Vec<String>,
    /// The FMUs' shared library; default: libqrm_fmu.so beside the qrm
    /// executable (`cargo build --release` builds both).
    #[arg(long, value_name = "FILE.so", env = "QRM_FMU_LIBRARY")]
    pub library: Option<PathBuf>,
}

/// `qrm link`.
#[derive(Debug, Args)]
pub struct LinkArgs {
    /// The instance whose services (sensors, cmd/road, cmd/damper, stats)
    /// are bridged, `tick` rung after each sample brought in; `params`
    /// (request-response) is not relayed by iceoryx2 0.10's link and stays
    /// local to the plant's host.
    #[arg(long)]
    pub instance: String,
    /// A Zenoh configuration file (JSON5), taken as it is; --connect and
    /// --listen are added to it. Without one: Zenoh's defaults, its
    /// low-latency transport (both peers must use it) and a reconnect after
    /// 100 ms doubling to 1 s.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// A Zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable).
    /// With --connect or --listen, multicast scouting is off: only the named
    /// peers are linked.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// How long the link polls for what answers before it sleeps again [us]:
    /// after a sample arrives from the plant's host, the clients' commands
    /// here (a command raises no event); in lockstep, also the plant's next
    /// sample after a command, and the other host's answer after anything
    /// sent there (a wake-up costs more than the poll).
    #[arg(long, default_value_t = 2000, value_name = "US")]
    pub answer_window_us: u64,
    /// Print what is bridged whenever it changes, and the link's counters every second.
    #[arg(long)]
    pub verbose: bool,
}

/// `qrm bench ...`.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// The full loop beside raw iceoryx2, UDP and Unix-socket ping-pongs.
    Loop(BenchLoopArgs),
    /// Wake-up latency of each wait strategy at 1 kHz and 10 kHz against clock_nanosleep.
    Jitter(BenchJitterArgs),
    /// Lockstep steps per second with the Rust controller and, given a Python, the Python one.
    Throughput(BenchThroughputArgs),
    /// The echo side of a raw ping-pong (started by `bench loop`).
    #[command(hide = true)]
    Serve(BenchServeArgs),
    /// A client flooding a plant's `params` service (started by `bench loop --flood-hz`).
    #[command(hide = true)]
    Flood(BenchFloodArgs),
    /// A Foxglove viewer subscribed to every channel (started by `bench loop --foxglove`).
    #[command(hide = true)]
    Viewer(BenchViewerArgs),
}

/// `qrm bench loop`.
#[derive(Debug, Args)]
pub struct BenchLoopArgs {
    /// Realtime step rate [Hz].
    #[arg(long, default_value_t = 1000.0, conflicts_with = "lockstep")]
    pub rate_hz: f64,
    /// Lockstep instead of realtime: back-to-back round trips.
    #[arg(long)]
    pub lockstep: bool,
    /// Length of the loop run [s].
    #[arg(long, default_value_t = 5.0)]
    pub duration_s: f64,
    /// How the controller and the baselines wait: poll or event; or hybrid,
    /// `qrm control`'s own default (in realtime it sleeps until shortly
    /// before the next sample is due, then polls), the baselines polling.
    #[arg(long, default_value = "poll", value_parser = ["poll", "event", "hybrid"])]
    pub wait: String,
    /// Realtime: how the plant waits for its deadlines (its own default is
    /// hybrid: sleep, then spin the last stretch). With spin, plant and
    /// controller busy-poll two cores between them.
    #[arg(long, value_enum, default_value = "hybrid")]
    pub plant_wait: WaitArg,
    /// Also run the loop with this many `qrm monitor` processes watching, and
    /// report both.
    #[arg(long, default_value_t = 0)]
    pub monitors: u32,
    /// Also run the loop with a misbehaving client flooding the plant's
    /// `params` service at this many requests per second (GETs, refused and
    /// unstable SETs), and with the same client paced alike but sending
    /// nothing (what a third process alone costs on this machine); report
    /// all three [Hz].
    #[arg(long, default_value_t = 0.0)]
    pub flood_hz: f64,
    /// Also run the loop with `qrm monitor --foxglove` serving it and a
    /// viewer subscribed to every channel, and report both.
    #[arg(long)]
    pub foxglove: bool,
    /// `zenoh`: the loop across hosts instead: the plant and a `qrm link`
    /// in one iceoryx2 domain, the controller and another `qrm link` in a
    /// second one, Zenoh over loopback; beside a raw Zenoh ping-pong of the
    /// same payloads. Needs a build with `--features zenoh`.
    #[arg(long, value_parser = ["zenoh"])]
    pub via: Option<String>,
    /// With --via zenoh: rounds of the loop and the raw Zenoh ping-pong,
    /// interleaved; the round of the median ratio is shown, every ratio listed.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=20))]
    pub rounds: u32,
    /// With --via zenoh: give each emulated host a core of its own, as two
    /// machines would have: host A (the plant, its `qrm link`, the raw
    /// ping-pong's sender) the first CPU this process may use, host B (the
    /// controller, its link, the echo) the second. Unpinned (the default),
    /// the scheduler moves their threads about: on two cores lockstep rounds
    /// then differ by up to 5x, while realtime runs are faster (a wake-up
    /// finds an idle core).
    #[arg(long)]
    pub pin_hosts: bool,
    /// One JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `qrm bench viewer`.
#[derive(Debug, Args)]
pub struct BenchViewerArgs {
    /// The live view's URL (ws://HOST:PORT).
    #[arg(long)]
    pub url: String,
}

/// `qrm bench jitter`.
#[derive(Debug, Args)]
pub struct BenchJitterArgs {
    /// Interleaved rounds of one second per strategy and rate.
    #[arg(long, default_value_t = 5)]
    pub rounds: u64,
    /// One JSON object instead of the tables.
    #[arg(long)]
    pub json: bool,
}

/// `qrm bench throughput`.
#[derive(Debug, Args)]
pub struct BenchThroughputArgs {
    /// Sim time per run [s] (1 kHz steps).
    #[arg(long, default_value_t = 20.0)]
    pub duration_s: f64,
    /// A python with the qrm_client package (`pip install ./clients/python`) and iceoryx2==0.10.0,
    /// to measure clients/python/skyhook.py on both backends too.
    #[arg(long, value_name = "PYTHON")]
    pub python: Option<PathBuf>,
    /// Measure only the native Python backend, not the pure-Python one as well.
    #[arg(long)]
    pub no_pure_python: bool,
    /// Runs of each, interleaved with raw iceoryx2 round trips; medians are reported.
    #[arg(long, default_value_t = 3)]
    pub rounds: u32,
    /// Also run the Python skyhook against a realtime plant at this rate [Hz] (0: not) and report
    /// the share of steps whose torque came fresh with age 1 and the round trip percentiles.
    #[arg(long, default_value_t = 0.0, value_name = "HZ")]
    pub python_realtime_hz: f64,
    /// Length of that realtime run [s].
    #[arg(long, default_value_t = 10.0)]
    pub python_realtime_s: f64,
    /// A skyhook controller FMU (inputs z_dot_m_s, beta_rad; output t_a_nm, e.g. from `qrm fmu
    /// export --model skyhook`): each round also runs `qrm control skyhook` and `qrm control fmu
    /// FMU`, and the ratio of their steps per second is reported.
    #[arg(long, value_name = "FMU")]
    pub fmu: Option<PathBuf>,
    /// One JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `qrm bench flood`.
#[derive(Debug, Args)]
pub struct BenchFloodArgs {
    /// Instance name of the plant.
    #[arg(long)]
    pub instance: String,
    /// Requests per second [Hz].
    #[arg(long)]
    pub rate_hz: f64,
    /// How long [s].
    #[arg(long)]
    pub duration_s: f64,
    /// Pace and poll as a flood would, but send nothing (the control run:
    /// what a third process alone costs the loop on this machine).
    #[arg(long)]
    pub dry: bool,
}

/// `qrm bench serve`.
#[derive(Debug, Args)]
pub struct BenchServeArgs {
    /// iox, udp, unix or zenoh.
    pub kind: String,
    /// Unique name of this ping-pong.
    #[arg(long)]
    pub name: String,
    /// poll or event.
    #[arg(long, default_value = "poll")]
    pub wait: String,
    /// zenoh: the pinger's endpoint to connect to.
    #[arg(long)]
    pub endpoint: Option<String>,
}

/// `qrm monitor`.
#[derive(Debug, Args)]
pub struct MonitorArgs {
    /// Instance name of the plant.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// Refresh interval [ms].
    #[arg(long, default_value_t = 250)]
    pub interval_ms: u64,
    /// Stream one JSON object per new snapshot instead of the live table.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many snapshots (0: until the plant's last).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
    /// Longest wait for the plant to appear, and for a new snapshot [s].
    #[arg(long, default_value_t = 10.0)]
    pub timeout_s: f64,
    /// Serve the plant's samples and stats over the Foxglove WebSocket
    /// protocol on this address instead of printing them (Foxglove,
    /// Lichtblick; open config/foxglove/qrm.json as the layout).
    #[arg(long, value_name = "HOST:PORT", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub foxglove: Option<String>,
    /// With --foxglove: samples per second sent to the viewers (the newest
    /// one each time; the stats go out at every snapshot) [Hz].
    #[arg(long, default_value_t = 100.0)]
    pub state_hz: f64,
}

/// `qrm set`.
#[derive(Debug, Args)]
pub struct SetArgs {
    /// Instance name of the plant.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// Changes as NAME=VALUE, applied one after the other in the order
    /// given (`c_s=12000 d_s=900`; `qrm get` lists the names, units and
    /// ranges).
    #[arg(value_name = "NAME=VALUE", required = true)]
    pub changes: Vec<String>,
    /// Let a safety limit become looser (or a timeout longer) while
    /// running; without it only tighter values are accepted.
    #[arg(long)]
    pub allow_looser: bool,
    /// Longest wait for the plant to appear, and for each answer [s].
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    /// One JSON object per answer instead of the text.
    #[arg(long)]
    pub json: bool,
}

/// `qrm get`.
#[derive(Debug, Args)]
pub struct GetArgs {
    /// Instance name of the plant.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// Parameters to show (default: every tunable one).
    #[arg(value_name = "NAME")]
    pub names: Vec<String>,
    /// Longest wait for the plant to appear, and for each answer [s].
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    /// One JSON object per parameter instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `qrm replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The run folder (written by `qrm plant`).
    #[arg(value_name = "RUN_DIR")]
    pub dir: PathBuf,
    /// Replay even when a file's SHA-256 is not the one summary.json recorded
    /// (to find the step a changed file differs at); row counts are still checked.
    #[arg(long)]
    pub ignore_digests: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `qrm export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The run folder (holding steps.qlog).
    #[arg(value_name = "RUN_DIR")]
    pub dir: PathBuf,
    /// Write the run as this MCAP file instead (the live view's channels at
    /// every step, JSON with JSON schemas, zstd; the summary, scenario, rover
    /// and tuning attached) for Foxglove, Lichtblick or PlotJuggler.
    #[arg(long, value_name = "FILE.mcap")]
    pub mcap: Option<PathBuf>,
    /// Replace trajectory.csv and commands.csv even where they hold more
    /// rows than the log has steps (without it they are kept, and the
    /// export stops saying so).
    #[arg(long)]
    pub force: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--mode` of `qrm plant`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Paced by the clock.
    Realtime,
    /// Waits for every external source's answer before each step.
    Lockstep,
}

/// `--wait` of `qrm plant`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitArg {
    /// clock_nanosleep to the deadline.
    Sleep,
    /// Busy until the deadline.
    Spin,
    /// Sleep to the deadline minus a margin, then spin.
    Hybrid,
}

/// `--road` and `--damper` of `qrm plant`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceArg {
    /// The scenario's road or controller.
    Internal,
    /// Commands on cmd/road or cmd/damper.
    External,
}

/// `--overrun` of `qrm plant`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OverrunArg {
    /// Run missed steps back to back, up to --max-burst of them.
    #[value(name = "catch_up")]
    CatchUp,
    /// Drop missed ticks; sim time slips.
    Skip,
    /// Stop after --halt-after overrun steps in a row.
    Halt,
}

/// `qrm plant`.
#[derive(Debug, Args)]
pub struct PlantArgs {
    /// Scenario file: the internal road and controller, duration and step.
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    /// Service settings (TOML); the built-in defaults when absent (those of
    /// the shipped config/plant.toml, wherever qrm runs from).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Instance name: services live under qrm/<instance>/.
    #[arg(long)]
    pub instance: Option<String>,
    /// realtime (paced by the clock) or lockstep (waits for every answer).
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
    /// Step rate [Hz] (overrides the scenario's dt_s).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Run length [s] (overrides the scenario's duration_s).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// How to wait for each deadline: sleep, spin or hybrid.
    #[arg(long, value_enum)]
    pub wait: Option<WaitArg>,
    /// Hybrid wait: spin this long before each deadline [us].
    #[arg(long)]
    pub margin_us: Option<f64>,
    /// Road input: internal (the scenario's road) or external (cmd/road).
    #[arg(long, value_enum)]
    pub road: Option<SourceArg>,
    /// Damper torque: internal (the scenario's controller) or external (cmd/damper).
    #[arg(long, value_enum)]
    pub damper: Option<SourceArg>,
    /// Overrun policy: catch_up, skip or halt. Its bound comes from --max-burst
    /// or --halt-after, else from the config file's policy of the same kind,
    /// else 10.
    #[arg(long, value_enum)]
    pub overrun: Option<OverrunArg>,
    /// catch_up: most missed steps run back to back after one stall.
    #[arg(long)]
    pub max_burst: Option<u64>,
    /// halt: overrun steps in a row that stop the run.
    #[arg(long)]
    pub halt_after: Option<u64>,
    /// SCHED_FIFO priority 1..99 (0: normal scheduler).
    #[arg(long)]
    pub priority: Option<u8>,
    /// Pin the plant to these CPUs (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub cpus: Option<Vec<usize>>,
    /// Lock every page in memory once it is faulted in (mlockall, on fault); the flight log's pages are faulted in ahead and released behind by a thread of its own.
    #[arg(long)]
    pub mlock: bool,
    /// Run with no command limit, no timeout, no fallback and no state watchdog
    /// (a non-finite state still stops the run). Printed at start, recorded in
    /// summary.json.
    #[arg(long)]
    pub no_limits: bool,
    /// Lockstep: longest wait for an answer [ms].
    #[arg(long)]
    pub lockstep_timeout_ms: Option<f64>,
    /// Longest wait for external sources to connect [s].
    #[arg(long)]
    pub connect_timeout_s: Option<f64>,
    /// Lockstep: injected command delays [steps, 0..=255], `N` or `damper=N,road=M`: a command
    /// answering sample k acts over step k + N (the internal controller's too; the scenario's
    /// own road is never delayed); samples carry it in their flags. Default: plant.toml's, else
    /// the scenario's `delay_steps`, else 0.
    #[arg(long, value_parser = parse_delay, value_name = "N")]
    pub delay_steps: Option<qrm_plant::DelaySteps>,
    /// Lockstep: the external sources' commands act as they did in this recorded realtime run
    /// (its steps.qlog: which sample each acting command answered, steps without one, the
    /// fallback), chosen from the live controllers' answers to every sample. With deterministic
    /// controllers this resimulates the realtime run bit for bit. The run is as long as that one.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "delay_steps")]
    pub delay_profile: Option<PathBuf>,
    /// Run folder (default runs/<instance>-<UTC time>, e.g. runs/default-20261221T141305Z). A folder that holds
    /// another run is refused unless --overwrite; it is locked for the run.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Replace the run already in the --record folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Skip the PNG plots of the run folder.
    #[arg(long)]
    pub no_plots: bool,
    /// Print summary.json instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The control laws `qrm control` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Law {
    /// T_a = 0.
    Passive,
    /// T_a = c_sky z_dot a cos(beta), saturated.
    Skyhook,
    /// A constant torque.
    Constant,
    /// An FMI 2.0 or 3.0 co-simulation FMU (the positional FMU path): its
    /// inputs from each sample, one doStep over the plant's step, its
    /// output the torque.
    Fmu,
}

/// How a client waits for samples.
#[derive(Debug, Args)]
pub struct ClientArgs {
    /// Instance name of the plant.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// poll (busy), event (sleep on tick) or hybrid (realtime: sleep until
    /// shortly before the next sample is due, then poll; lockstep: poll).
    #[arg(long, default_value = "hybrid", value_parser = ["poll", "event", "hybrid"])]
    pub wait: String,
    /// Longest wait for the plant to appear [s].
    #[arg(long, default_value_t = 10.0)]
    pub connect_timeout_s: f64,
    /// Longest wait for the next sample; past it the plant is taken as gone
    /// (`qrm control fmu`, `qrm rig fmu`: also the longest FMU call; past
    /// it the FMU is taken as hung and the process exits 1) [s].
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
    /// When the plant is gone, wait this long for a plant on the instance
    /// again (a restarted one) and go on answering it; 0: exit [s].
    #[arg(long, default_value_t = 0.0)]
    pub resume_s: f64,
    /// Take the command source over from the client that owns it now (it is
    /// told, and stops); without it, a source owned by a live client is
    /// refused and this client exits 1 naming the owner's process.
    #[arg(long)]
    pub take_over: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `qrm control`.
#[derive(Debug, Args)]
pub struct ControlArgs {
    /// The control law.
    #[arg(value_enum)]
    pub law: Law,
    /// The FMU of `qrm control fmu`: an FMI 2.0 or 3.0 co-simulation FMU
    /// (binaries/linux64 or binaries/x86_64-linux). By default each FMU
    /// input named like a sample field (z_dot_m_s, beta_rad, ..., t_s) gets
    /// that field and the output t_a_nm is the torque [N m]; --map says
    /// otherwise.
    #[arg(value_name = "FMU", required_if_eq("law", "fmu"))]
    pub fmu: Option<PathBuf>,
    /// `qrm control fmu`: a TOML map of the FMU's names: [parameters]
    /// name = value (set before initialization), [inputs.NAME] field =
    /// "z_dot_m_s", scale, sign (input = sign * scale * field), [output]
    /// name, scale, sign (torque = sign * scale * output).
    #[arg(long, value_name = "MAP.toml")]
    pub map: Option<PathBuf>,
    /// `qrm control fmu`: print every message the FMU logs (it runs with
    /// loggingOn); without it, only its warnings and errors.
    #[arg(long)]
    pub fmu_logging: bool,
    #[command(flatten)]
    pub client: ClientArgs,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Skyhook damping [N s/m].
    #[arg(long, default_value_t = 2000.0)]
    pub c_sky_n_s_m: f64,
    /// Skyhook torque limit [N m].
    #[arg(long)]
    pub max_torque_nm: Option<f64>,
    /// Constant torque [N m].
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub torque_nm: f64,
}

/// `qrm rig`.
#[derive(Debug, Args)]
pub struct RigArgs {
    /// `fmu`: play an FMI 2.0 or 3.0 co-simulation FMU (the positional
    /// ROAD.fmu): its outputs u_m [m] and u_dot_m_s [m/s] at the time each
    /// answer acts at; an input t_s, if it has one, gets that time [s].
    #[arg(value_enum, requires = "road_fmu")]
    pub source: Option<RigSource>,
    /// The road FMU of `qrm rig fmu`.
    #[arg(value_name = "ROAD.fmu")]
    pub road_fmu: Option<PathBuf>,
    /// `qrm rig fmu`: print every message the FMU logs; without it, only
    /// its warnings and errors.
    #[arg(long)]
    pub fmu_logging: bool,
    #[command(flatten)]
    pub client: ClientArgs,
    /// Play this scenario's road (any kind, sine sweeps included).
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with_all = ["drive", "source"],
        required_unless_present_any = ["drive", "source"]
    )]
    pub scenario: Option<PathBuf>,
    /// Play this drive file (CSV t_s,u_m[,u_dot_m_s]).
    #[arg(long, value_name = "FILE.csv", conflicts_with = "source")]
    pub drive: Option<PathBuf>,
}

/// What `qrm rig` plays besides a scenario or a drive file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RigSource {
    /// An FMU's outputs u_m and u_dot_m_s.
    Fmu,
}

/// `qrm estop`.
#[derive(Debug, Args)]
pub struct EstopArgs {
    /// Instance name of the plant.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// The command service to send the request on (either works, whoever
    /// owns it and whether the source is internal or external).
    #[arg(long, value_enum, default_value = "damper")]
    pub service: EstopService,
    /// Longest wait for the plant to appear and to confirm [s].
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
}

/// A command service of the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EstopService {
    /// `cmd/road`.
    Road,
    /// `cmd/damper`.
    Damper,
}

/// `qrm demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Scenario the plant and the rig play (default: the demo's own, built
    /// into qrm: config/scenarios/demo.toml, so the demo runs from any folder).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Run length [s].
    #[arg(long, default_value_t = 5.0)]
    pub duration_s: f64,
    /// Step rate [Hz].
    #[arg(long, default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// How the rig and the controller wait for samples.
    #[arg(long, default_value = "hybrid", value_parser = ["poll", "event", "hybrid"])]
    pub client_wait: String,
    /// Run folder (default runs/demo-<UTC time>, e.g. runs/demo-20261221T141305Z).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// Where the rover parameters come from.
#[derive(Debug, Args)]
pub struct RoverArg {
    /// Rover parameter file (TOML, the keys of config/rover.toml); the
    /// paper's Table 1 when absent.
    #[arg(long, value_name = "FILE")]
    pub rover: Option<PathBuf>,
}

/// `qrm equilibrium`.
#[derive(Debug, Args)]
pub struct EquilibriumArgs {
    #[command(flatten)]
    pub rover: RoverArg,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Rig plate height [m].
    #[arg(
        long,
        value_name = "M",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub plate_m: f64,
    /// Constant active torque [N m].
    #[arg(
        long,
        value_name = "NM",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub torque_nm: f64,
}

/// `qrm simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario file (TOML; see the README's "Scenario files").
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Step [s], overriding the scenario's dt_s (a whole number of ns).
    #[arg(long, value_name = "S")]
    pub dt: Option<f64>,
    /// Run length [s], overriding the scenario's duration_s (a whole number
    /// of steps): the offline twin of `qrm plant --duration-s`.
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// Integrator, overriding the scenario's.
    #[arg(long, value_parser = parse_integrator)]
    pub integrator: Option<IntegratorKind>,
    /// Input sampling, overriding the scenario's: `exact` evaluates the road
    /// at the RK stage times, `sampled` holds u_k + u_dot_k (t - t_k) and T_a
    /// over each step as an external rig delivers them.
    #[arg(long, value_parser = parse_inputs)]
    pub inputs: Option<InputSampling>,
    /// JSON array of phases [rad] replacing the seeded phases of an iso8608
    /// road (N from its length).
    #[arg(long, value_name = "FILE")]
    pub phases: Option<PathBuf>,
    /// Injected delay of the internal controller [steps, 0..=255]: its torque computed from
    /// sample k acts over step k + N (torque 0 before the first); default: the scenario's
    /// `delay_steps`.
    #[arg(long, value_parser = parse_delay, value_name = "N")]
    pub delay_steps: Option<qrm_plant::DelaySteps>,
    /// Service settings (TOML) whose `[limits]` the internal road and
    /// controller pass, as in `qrm plant`; the built-in defaults when absent
    /// (those of the shipped config/plant.toml).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// No command limit on the internal sources (as `qrm plant --no-limits`).
    #[arg(long)]
    pub no_limits: bool,
    /// Trajectory CSV to write.
    #[arg(long, value_name = "FILE.csv")]
    pub out: PathBuf,
    /// Also draw the trajectory to this PNG.
    #[arg(long, value_name = "FILE.png")]
    pub plot: Option<PathBuf>,
    /// Print the ride metrics as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `qrm study`.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// First value (default per study: cs 1000, ds 100, phi0 1e-6, waviness 1.5).
    #[arg(long)]
    pub from: Option<f64>,
    /// Last value (default: cs 20000, ds 2000, phi0 256e-6, waviness 3.0).
    #[arg(long)]
    pub to: Option<f64>,
    /// Number of points, both ends included (default: 39, 39, 17, 16).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Space the points geometrically (the default for phi0).
    #[arg(long)]
    pub log: bool,
    /// Space the points linearly (the default except for phi0).
    #[arg(long, conflicts_with = "log")]
    pub linear: bool,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Integration step [s] (RK4, road at the stage times).
    #[arg(long, value_name = "S", default_value_t = 0.001)]
    pub dt: f64,
    /// Random-road realisations averaged per point (phi0, waviness).
    #[arg(long, default_value_t = 4)]
    pub seeds: u64,
    /// Phi0 held by the waviness study [m^2/(rad/m)] (class C).
    #[arg(long, default_value_t = 16e-6)]
    pub phi0: f64,
    /// Waviness held by the phi0 study.
    #[arg(long, default_value_t = 2.0)]
    pub waviness: f64,
    /// Folder for the CSV, the PNG and the findings.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print the table and findings as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_integrator(s: &str) -> Result<IntegratorKind, String> {
    s.parse().map_err(|e: qrm_plant::FieldError| e.to_string())
}

fn parse_delay(s: &str) -> Result<qrm_plant::DelaySteps, String> {
    s.parse().map_err(|e: qrm_plant::FieldError| e.to_string())
}

fn parse_inputs(s: &str) -> Result<InputSampling, String> {
    s.parse().map_err(|e: qrm_plant::FieldError| e.to_string())
}

/// The subcommands of the command the first word of `words` names (or of
/// `qrm` itself), comma separated: for the error of an unknown one.
pub fn subcommands_of(words: &[String]) -> Option<String> {
    use clap::CommandFactory;
    let root = Cli::command();
    let cmd = match words.first() {
        Some(w) => root
            .find_subcommand(w)
            .filter(|c| c.has_subcommands())
            .unwrap_or(&root),
        None => &root,
    };
    let names: Vec<&str> = cmd
        .get_subcommands()
        .map(|c| c.get_name())
        .filter(|n| *n != "help")
        .collect();
    (!names.is_empty()).then(|| names.join(", "))
}

/// `qrm report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A realtime run folder (with its steps.qlog, scenario.toml and rover.toml).
    #[arg(value_name = "RUN_DIR")]
    pub run_dir: PathBuf,
    /// The controller for the resimulations, a shell command with `{instance}` where the
    /// instance goes; default: `qrm control` with the scenario's own law.
    #[arg(long, value_name = "CMD")]
    pub controller_cmd: Option<String>,
    /// Folder for report.json, report.png and the two resimulations (default RUN_DIR/report).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Report on a folder whose files' SHA-256 are not the ones its
    /// summary.json recorded (or cannot be checked); without it such a
    /// folder is refused, as by `qrm replay`.
    #[arg(long)]
    pub ignore_digests: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `qrm study ...`.
#[derive(Debug, Subcommand)]
pub enum StudyCommand {
    /// Torsion spring stiffness c_s on the cosine bump: beta and z against c_s.
    Cs(StudyArgs),
    /// Torsion damper d_s on the cosine bump.
    Ds(StudyArgs),
    /// ISO 8608 road roughness Phi0 on the random road.
    Phi0(StudyArgs),
    /// ISO 8608 waviness on the random road.
    Waviness(StudyArgs),
    /// What latency costs: one lockstep run per injected delay, the ride metrics against delay,
    /// the latency budget and the linear delay margin.
    Latency(LatencyStudyArgs),
}

impl StudyCommand {
    /// The parametric study and its arguments, if this is one.
    pub fn parametric(&self) -> Option<(StudyKind, &StudyArgs)> {
        match self {
            StudyCommand::Cs(a) => Some((StudyKind::Cs, a)),
            StudyCommand::Ds(a) => Some((StudyKind::Ds, a)),
            StudyCommand::Phi0(a) => Some((StudyKind::Phi0, a)),
            StudyCommand::Waviness(a) => Some((StudyKind::Waviness, a)),
            StudyCommand::Latency(_) => None,
        }
    }
}

/// `qrm study latency`.
#[derive(Debug, Args)]
pub struct LatencyStudyArgs {
    /// The scenario (its road, controller and length).
    #[arg(long, value_name = "FILE")]
    pub scenario: PathBuf,
    #[command(flatten)]
    pub rover: RoverArg,
    /// Delays [steps]: a range `A..B` (both included, every `--step`) or a list `0,1,3,20`;
    /// 0 is always run (the budget's reference).
    #[arg(long, default_value = "0..40")]
    pub delays: String,
    /// Spacing of a `--delays` range [steps].
    #[arg(long, default_value_t = 1)]
    pub step: u32,
    /// Budget tolerance: the largest delay keeping each metric within this of its zero-delay
    /// value [%].
    #[arg(long, default_value_t = 5.0)]
    pub tolerance_pct: f64,
    /// An external controller started per delay instead of the scenario's own one: a shell
    /// command with `{instance}` where the instance goes (e.g. "qrm control skyhook --instance
    /// {instance}"); each point is a lockstep plant run with --delay-steps N.
    #[arg(long, value_name = "CMD")]
    pub controller_cmd: Option<String>,
    /// The controller's linear gain on z_dot for the linear margin [N s] (T = gain z_dot);
    /// default: the scenario controller's own linearization (an external controller should
    /// declare it).
    #[arg(long, value_name = "N_S")]
    pub gain_n_s: Option<f64>,
    /// Also replay this recorded realtime run's delay profile (lockstep `--delay-profile`, with
    /// `--controller-cmd` or `qrm control` running that run's scenario law) and place it among
    /// the fixed delays: what the jitter measured in that run costs.
    #[arg(long, value_name = "RUN_DIR")]
    pub profile: Option<PathBuf>,
    /// Threads for internal-controller runs (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Folder for latency.csv, latency.json and latency.png.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print the study as JSON.
    #[arg(long)]
    pub json: bool,
}
