//! The `selfcal` command line: one binary, one subcommand per job.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use nalgebra::{Rotation3, Translation3};
use selfcal::calib::pipeline;
use selfcal::config::{Config, DEFAULT_CONFIG_NAME, DEFAULT_CONFIG_TOML};
use selfcal::model::{ArmConfig, JOINTS, JointVector, Pose, Sign};
use selfcal::sim::fri_server::Protocol;

#[derive(Parser)]
#[command(
    name = "selfcal",
    version,
    about = "Self-calibration of a KUKA LBR iiwa 7 R800 with a magnetic coupling and three precision spheres"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// What to log, as `RUST_LOG` takes it (`warn`, `selfcal=debug,info`); wins over
    /// `RUST_LOG` [default: selfcal=info,warn].
    #[arg(long, global = true, value_name = "FILTER")]
    log: Option<String>,
    /// How log lines are written to stderr: `journal` prefixes each with its syslog priority
    /// (`<4>` a warning) for systemd's journal; `auto` picks it when stderr is the journal.
    #[arg(long, global = true, value_enum, default_value_t = LogFormatArg::Auto)]
    log_format: LogFormatArg,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum LogFormatArg {
    Auto,
    Text,
    Journal,
}

impl From<LogFormatArg> for selfcal::logging::LogFormat {
    fn from(format: LogFormatArg) -> Self {
        match format {
            LogFormatArg::Auto => Self::Auto,
            LogFormatArg::Text => Self::Text,
            LogFormatArg::Journal => Self::Journal,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// The full paper campaign against the built-in simulator, on a virtual clock by default.
    DryRun(DryRunArgs),
    /// The daemon beside a cell: the configured backend, the gRPC API, one campaign at a time
    /// on request (`selfcal ctl start`) or at start (`service.autostart`). SIGTERM stops it
    /// safely; see the README's "Running as a service".
    Run {
        #[arg(long)]
        config: PathBuf,
    },
    /// The robot side of the FRI-style UDP protocol, served by the simulator (docs/PROTOCOL.md).
    SimRobot(SimRobotArgs),
    /// Calibrate a kinematic model from a campaign's recordings.
    Calibrate(CalibrateArgs),
    /// Which kinematic parameters a pose set identifies: Algorithm 1 and the observability
    /// indices, for the paper's 29 configurations and for a campaign's (or a planned sweep's)
    /// poses.
    Identify {
        /// A campaign folder whose recorded poses to analyse (default: the configured sweep,
        /// planned on the nominal model, as a campaign would record it).
        #[arg(long)]
        store: Option<PathBuf>,
        /// Cell configuration (default: the one stored with the campaign, else the built-in
        /// paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Configurations of the Algorithm 1 run (the paper used 29).
        #[arg(long, default_value_t = 29)]
        configurations: usize,
    },
    /// Compare models against tracker measurements (Table 5 statistics).
    Validate {
        /// A calibrated model file (as `selfcal calibrate` writes it).
        #[arg(long)]
        model: PathBuf,
        /// Tracker measurements: CSV with columns q1_rad..q7_rad, x_mm, y_mm, z_mm (world frame).
        #[arg(long)]
        measurements: PathBuf,
        /// Cell configuration whose base and tool frames the comparison shares (default: the
        /// built-in paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Export a campaign's recordings for other tools.
    Export(ExportArgs),
    /// Command-line client of a running daemon.
    Ctl(CtlArgs),
    /// Cell configuration files.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Write a campaign's plan as a file to read, edit and run (`dry-run --tracker --plan`).
    #[command(subcommand)]
    Plan(PlanCommand),
    /// Kinematics of the configured robot, for checking poses by hand.
    #[command(subcommand)]
    Model(ModelCommand),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ExportFormat {
    /// poses.csv (one row per finished pose) and samples.csv (one row per raw sample).
    Csv,
    /// One MCAP file: every sample and every finished pose as protobuf messages whose schema
    /// the file carries (Foxglove opens it as it is), zstd-compressed, with the campaign's
    /// metadata.
    Mcap,
}

#[derive(clap::Args)]
struct ExportArgs {
    /// The campaign folder (holding campaign.sqlite).
    #[arg(long)]
    store: PathBuf,
    #[arg(long, value_enum)]
    format: ExportFormat,
    /// Where to write: a folder for CSV (default `<store>/export-csv`), a file for MCAP
    /// (default `<store>/campaign.mcap`).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args)]
struct CtlArgs {
    /// The daemon's API.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    address: String,
    /// A file holding the bearer token (first line), when the daemon has one.
    #[arg(long)]
    token_file: Option<PathBuf>,
    #[command(subcommand)]
    command: CtlSubcommand,
}

#[derive(Subcommand)]
enum CtlSubcommand {
    /// The daemon's state and the current campaign's progress.
    Status,
    /// Start a campaign, or resume the last unfinished one.
    Start {
        /// Start a new campaign even if the last one is unfinished.
        #[arg(long)]
        new: bool,
        /// A reduced sweep of this many poses per sphere (new campaigns only).
        #[arg(long)]
        poses_per_sphere: Option<u32>,
        /// Record the poses of this sphere plan file (`selfcal plan spheres` writes one),
        /// pushed to the daemon; a new campaign only. With --tracker, a tracker plan file
        /// (`selfcal plan tracker`).
        #[arg(long, conflicts_with = "poses_per_sphere")]
        plan: Option<PathBuf>,
        /// The tracker campaign (docs/TRACKER.md) with the daemon's configured tracker: the
        /// paper's plan, or --plan's.
        #[arg(long, conflicts_with = "poses_per_sphere")]
        tracker: bool,
    },
    /// Abort the running campaign safely (the recorded poses stay; `start` resumes it).
    Abort,
    /// Print every status change.
    Watch,
    /// Print the finished poses as JSON lines, following a running campaign to its end.
    Poses {
        /// The campaign (default: the current or last one).
        #[arg(long, default_value = "")]
        campaign: String,
        /// The first sequence number to print (a reconnecting reader gives its last + 1).
        #[arg(long, default_value_t = 1)]
        from: u64,
        /// Include every raw sample of each recorded pose.
        #[arg(long)]
        samples: bool,
    },
    /// Print a campaign's calibrated model file.
    Calibration {
        #[arg(long, default_value = "")]
        campaign: String,
    },
}

#[derive(clap::Args)]
struct DryRunArgs {
    /// Poses per sphere, spread evenly over the sweep grid (default: the whole grid, 625).
    #[arg(long)]
    poses_per_sphere: Option<usize>,
    /// Run at the robot's pace instead of on the virtual clock.
    #[arg(long)]
    realtime: bool,
    /// Seed of every noise source (default: the configuration's).
    #[arg(long)]
    seed: Option<u64>,
    /// A simulated cell and its faults (a file in sim/). A resumed campaign keeps its own.
    #[arg(long, conflicts_with = "resume")]
    scenario: Option<PathBuf>,
    /// The campaign folder to create (default: <store path>/dry-run-<unix time>).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Resume the campaign in this folder, keeping its seed and scenario.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Cell configuration (default: the built-in paper cell).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run the campaign only: no calibration and validation at its end.
    #[arg(long)]
    no_calibrate: bool,
    /// Run the tracker campaign instead of the spheres' (the paper's Section 4.3: arcs of
    /// joints 1, 2, 5, 6, 7 for the frames, 284 configurations spread like Table 3), measured
    /// by the simulated laser tracker, then the laser calibration from its store.
    #[arg(long, conflicts_with = "poses_per_sphere")]
    tracker: bool,
    /// With --tracker: serve the simulated tracker on loopback by the tracker service
    /// (proto/tracker.proto) and measure through its client, as a real tracker's bridge is.
    #[arg(long, requires = "tracker")]
    tracker_over_grpc: bool,
    /// Record the poses of this plan file instead of the grid's: a sphere plan (`selfcal plan
    /// spheres`), or with --tracker a tracker plan (`selfcal plan tracker`). Poses the robot
    /// cannot reach are skipped, with the reason, before it moves.
    #[arg(long, conflicts_with_all = ["poses_per_sphere", "resume"])]
    plan: Option<PathBuf>,
    /// Where the simulated robot runs: in this process, or as `selfcal sim-robot` in its own
    /// process over UDP on loopback in real time, speaking selfcal's FRI-style protocol
    /// (fri-udp) or KUKA's FRI itself with the Cartesian impedance on this side (kuka-fri).
    #[arg(long, value_enum, default_value_t = BackendArg::Sim)]
    backend: BackendArg,
    /// The FRI version `--backend kuka-fri` speaks: 1.15 (1.14 to 1.16), 2.5 or 2.7.
    #[arg(long, default_value = "1.15")]
    fri_version: selfcal::hal::kuka_fri::FriVersion,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BackendArg {
    Sim,
    FriUdp,
    KukaFri,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ProtocolArg {
    /// selfcal's FRI-style protocol (docs/PROTOCOL.md).
    Selfcal,
    /// KUKA's Fast Robot Interface, as a Sunrise controller speaks it.
    KukaFri,
}

#[derive(clap::Args)]
struct SimRobotArgs {
    /// Address to listen on (port 0: any free port; the first line printed names it).
    #[arg(long, default_value = "0.0.0.0:30200")]
    listen: std::net::SocketAddr,
    /// The client's address: the only one whose datagrams are accepted.
    #[arg(long)]
    peer: std::net::SocketAddr,
    /// A simulated cell and its faults (a file in sim/).
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Cell configuration (default: the built-in paper cell).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of every noise source (default: the configuration's).
    #[arg(long)]
    seed: Option<u64>,
    /// Answers missed in a row after which commanding ends (1 to 10000).
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    max_missed: u32,
    /// Also stop when standard input closes (for a parent process that owns this one).
    #[arg(long)]
    stop_on_stdin_close: bool,
    /// The protocol to serve.
    #[arg(long, value_enum, default_value_t = ProtocolArg::Selfcal)]
    protocol: ProtocolArg,
    /// The FRI version `--protocol kuka-fri` speaks: 1.15 (1.14 to 1.16), 2.5 or 2.7.
    #[arg(long, default_value = "1.15")]
    fri_version: selfcal::hal::kuka_fri::FriVersion,
}

#[derive(clap::Args)]
struct CalibrateArgs {
    /// The campaign folder (holding campaign.sqlite).
    #[arg(long)]
    store: PathBuf,
    /// Cell configuration (default: the one stored with the campaign); its [calibration]
    /// section sets what ours fits.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Which calibration: ours (the configuration's [calibration]), the paper's (Table 2's 21
    /// parameters by Nelder-Mead on 100 poses a sphere), or both, side by side.
    #[arg(long, value_enum, default_value_t = MethodArg::Ours)]
    method: MethodArg,
    /// Ours' solver: Levenberg-Marquardt (default), Nelder-Mead, or both, side by side; each
    /// writes its own calibrated.ours.<solver>.toml.
    #[arg(long, value_enum, default_value_t = SolverArg::Lm)]
    solver: SolverArg,
    /// Ours' loss on the per-pose deviations.
    #[arg(long, value_enum, default_value_t = LossArg::Huber)]
    loss: LossArg,
    /// Ours on at most this many poses per sphere, spread over the sweep (the paper used 100).
    #[arg(long, value_parser = clap::value_parser!(u32).range(2..))]
    sample_per_sphere: Option<u32>,
    /// Tracker measurements to validate against (default: validation.csv in the campaign
    /// folder, when there is one): Table 5 and Figures 11 and 12 in plots/.
    #[arg(long)]
    measurements: Option<PathBuf>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MethodArg {
    Ours,
    Paper,
    Both,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SolverArg {
    Lm,
    NelderMead,
    Both,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum LossArg {
    Huber,
    Squared,
}

#[derive(Subcommand)]
enum PlanCommand {
    /// The tracker campaign's plan: the arcs for the base and tool frames and the laser
    /// calibration's configurations spread like Table 3, planned on the nominal model.
    Tracker {
        /// Where to write it (TOML, joint angles in degrees; docs/TRACKER.md).
        #[arg(long)]
        out: PathBuf,
        /// Cell configuration (default: the built-in paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seed of the calibration configurations' draw (default: the configuration's).
        #[arg(long)]
        seed: Option<u64>,
    },
    /// A sphere campaign's plan: the configured grid's poses in the campaign's order (or this
    /// many a sphere spread over it), each checked against the robot's reach.
    Spheres {
        /// Where to write it (TOML, angles in degrees; docs/CALIBRATION.md, "Plans").
        #[arg(long)]
        out: PathBuf,
        /// Cell configuration (default: the built-in paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Poses per sphere, spread over the grid (default: the whole grid).
        #[arg(long)]
        poses_per_sphere: Option<usize>,
        /// This many poses in all, chosen from the grid's reachable poses by what they teach
        /// the fit (D-optimal for the configured method's parameters, at least 5 a sphere)
        /// and ordered for the robot.
        #[arg(long, conflicts_with = "poses_per_sphere")]
        optimal: Option<usize>,
        /// The most poses spread over the grid (the same count on each sphere) whose
        /// predicted robot time is at most this many minutes.
        #[arg(long, conflicts_with_all = ["poses_per_sphere", "optimal"])]
        minutes: Option<f64>,
        /// Each axis's first, middle and last value: all their combinations (81 a sphere) or
        /// a balanced fraction of them (54 or 27), ordered for the robot.
        #[arg(long, conflicts_with_all = ["poses_per_sphere", "optimal", "minutes"])]
        factorial: Option<FactorialArg>,
        /// The cell's validation error no fitted parameter explains [mm], for the predicted
        /// accuracy (default: the simulated real cell's; measure your cell's with one full
        /// campaign validated by a tracker).
        #[arg(long, default_value_t = selfcal::calib::selection::UNMODELLED_ERROR_MM, allow_hyphen_values = true, value_parser = millimetres)]
        unmodelled_error_mm: f64,
        /// Each pose's recording [s], written into the plan (default: the configuration's
        /// process.record_hold_s, the paper's 1 s). The fit uses a recording's mean joints,
        /// valid from its first sample on a seated coupling: 0.25 s calibrates as 1 s does on
        /// the simulated real cell (docs/PERFORMANCE.md, "Dwell times") and leaves a budget's
        /// time to poses.
        #[arg(long, allow_hyphen_values = true, value_parser = record_seconds)]
        record_hold_s: Option<f64>,
    },
    /// Checks a sphere plan file against the cell: which poses the robot cannot reach, and
    /// why (what a campaign of it would skip before the robot moves).
    Check {
        file: PathBuf,
        /// Cell configuration (default: the built-in paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
        /// As for `plan spheres`.
        #[arg(long, default_value_t = selfcal::calib::selection::UNMODELLED_ERROR_MM, allow_hyphen_values = true, value_parser = millimetres)]
        unmodelled_error_mm: f64,
    },
}

/// `plan spheres --factorial`: which part of the three-level factorial.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FactorialArg {
    Whole,
    TwoThirds,
    Third,
}

#[derive(Subcommand)]
enum ConfigCommand {
    /// Validate a configuration file and print the effective configuration.
    Check { file: PathBuf },
    /// Print the built-in configuration (the paper's cell), a starting point for your own.
    Default,
}

#[derive(Subcommand)]
enum ModelCommand {
    /// Forward kinematics: the TCP pose and arm angle of a joint vector.
    Fk {
        /// Joint angles q1..q7 in degrees, comma separated (spaces allowed when quoted).
        #[arg(long, required = true, value_delimiter = ',', allow_hyphen_values = true, value_parser = number)]
        joints_deg: Vec<f64>,
        /// Configuration file (default: the built-in paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Inverse kinematics: every solution for a TCP pose at an arm angle.
    Ik {
        /// TCP pose in the world frame: x, y, z [mm], roll, pitch, yaw [deg], comma separated.
        #[arg(long, required = true, value_delimiter = ',', allow_hyphen_values = true, value_parser = number)]
        tcp: Vec<f64>,
        /// Arm angle [deg].
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        arm_angle_deg: f64,
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// A number of a comma-separated list, spaces around it allowed (`"10, -20"`).
fn number(text: &str) -> Result<f64, String> {
    text.trim()
        .parse()
        .map_err(|_| format!("`{}` is not a number", text.trim()))
}

/// A length of 0 mm or more (`--unmodelled-error-mm`).
fn millimetres(text: &str) -> Result<f64, String> {
    match number(text)? {
        mm if mm.is_finite() && mm >= 0.0 => Ok(mm),
        mm => Err(format!("{mm} mm: give 0 or more millimetres")),
    }
}

fn record_seconds(text: &str) -> Result<f64, String> {
    let (lo, hi) = selfcal::config::RECORD_HOLD_RANGE_S;
    match number(text)? {
        s if (lo..=hi).contains(&s) => Ok(s),
        s => Err(format!("{s} s: give {lo} to {hi} s a pose")),
    }
}

fn main() -> ExitCode {
    let missing = selfcal::cpu::missing_features();
    if !missing.is_empty() {
        eprintln!(
            "error: this selfcal was built for x86-64-v3 and this CPU lacks {}: \
             rebuild it with RUSTFLAGS=\"-C target-cpu=x86-64\" cargo build --release",
            missing.join(", ")
        );
        return ExitCode::FAILURE;
    }
    let cli = Cli::parse();
    if let Err(error) = selfcal::logging::init(cli.log.as_deref(), cli.log_format.into()) {
        eprintln!("error: --log / RUST_LOG: {error}");
        return ExitCode::FAILURE;
    }
    let daemon = matches!(cli.command, Command::Run { .. });
    let mut out = std::io::stdout().lock();
    match run(&mut out, cli.command) {
        Ok(code) => code,
        // A reader that closed the pipe (`selfcal ... | head`) has what it wanted.
        Err(error) if is_broken_pipe(&error) => ExitCode::SUCCESS,
        Err(error) => {
            // The daemon's last word goes to its log (the journal under systemd); a command's
            // to its user.
            if daemon {
                tracing::error!("{error:#}");
            } else {
                eprintln!("error: {error:#}");
            }
            ExitCode::FAILURE
        }
    }
}

fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error
        .downcast_ref::<std::io::Error>()
        .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
}

fn run(out: &mut impl Write, command: Command) -> Result<ExitCode> {
    match command {
        Command::DryRun(args) => dry_run(out, args),
        Command::Run { config } => {
            selfcal::service::run(&config)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::SimRobot(args) => sim_robot(out, args),
        Command::Calibrate(args) => calibrate(out, args),
        Command::Identify {
            store,
            config,
            configurations,
        } => identify(out, store.as_deref(), config.as_deref(), configurations),
        Command::Validate {
            model,
            measurements,
            config,
        } => validate(out, &model, &measurements, config.as_deref()),
        Command::Export(args) => export(out, args),
        Command::Ctl(args) => ctl(out, args),
        Command::Config(ConfigCommand::Check { file }) => config_check(out, &file),
        Command::Plan(PlanCommand::Tracker {
            out: path,
            config,
            seed,
        }) => plan_tracker(out, &path, config.as_deref(), seed),
        Command::Plan(PlanCommand::Spheres {
            out: path,
            config,
            poses_per_sphere,
            optimal,
            minutes,
            factorial,
            unmodelled_error_mm,
            record_hold_s,
        }) => plan_spheres(
            out,
            &path,
            config.as_deref(),
            SphereBudget::of(poses_per_sphere, optimal, minutes, factorial),
            unmodelled_error_mm,
            record_hold_s,
        ),
        Command::Plan(PlanCommand::Check {
            file,
            config,
            unmodelled_error_mm,
        }) => plan_check(out, &file, config.as_deref(), unmodelled_error_mm),
        Command::Config(ConfigCommand::Default) => {
            write!(out, "{DEFAULT_CONFIG_TOML}")?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Model(ModelCommand::Fk { joints_deg, config }) => {
            model_fk(out, &joints_deg, config.as_deref())
        }
        Command::Model(ModelCommand::Ik {
            tcp,
            arm_angle_deg,
            config,
        }) => model_ik(out, &tcp, arm_angle_deg, config.as_deref()),
    }
}

fn export(out: &mut impl Write, args: ExportArgs) -> Result<ExitCode> {
    use selfcal::emit::ExportFormat as Format;
    let format = match args.format {
        ExportFormat::Csv => Format::Csv,
        ExportFormat::Mcap => Format::Mcap,
    };
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} poses | {elapsed} | ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut progress = ExportBar(bar);
    let exported = selfcal::emit::export_campaign(&args.store, format, args.out, &mut progress);
    progress.0.finish_and_clear();
    let (campaign, report) = exported?;
    writeln!(
        out,
        "exported {} poses and {} samples of campaign {campaign}:",
        report.poses, report.samples
    )?;
    for file in &report.files {
        writeln!(out, "  {}", file.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The export's progress on stderr (indicatif draws nothing when stderr is not a terminal).
struct ExportBar(indicatif::ProgressBar);

impl selfcal::emit::ExportProgress for ExportBar {
    fn poses(&mut self, done: u64, total: u64) {
        self.0.set_length(total);
        self.0.set_position(done);
    }
}

fn ctl(out: &mut impl Write, args: CtlArgs) -> Result<ExitCode> {
    use selfcal::service::client::{self, BearerToken, CtlCommand};
    let token = match &args.token_file {
        Some(path) => BearerToken::from_file(path)?,
        None => BearerToken::new(None)?,
    };
    let command = match args.command {
        CtlSubcommand::Status => CtlCommand::Status,
        CtlSubcommand::Start {
            new,
            poses_per_sphere,
            plan,
            tracker,
        } => CtlCommand::Start {
            new_campaign: new,
            poses_per_sphere,
            plan,
            tracker,
        },
        CtlSubcommand::Abort => CtlCommand::Abort,
        CtlSubcommand::Watch => CtlCommand::Watch,
        CtlSubcommand::Poses {
            campaign,
            from,
            samples,
        } => CtlCommand::Poses {
            campaign,
            from_sequence: from,
            include_samples: samples,
        },
        CtlSubcommand::Calibration { campaign } => CtlCommand::Calibration { campaign },
    };
    client::run(&args.address, token, command, out)?;
    Ok(ExitCode::SUCCESS)
}

fn config_check(out: &mut impl Write, file: &Path) -> Result<ExitCode> {
    let config = Config::load(file)?;
    let text =
        std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
    let effective = Config::effective_toml(&text, file)?;
    writeln!(
        out,
        "# {} is valid. Effective configuration:",
        file.display()
    )?;
    writeln!(out, "{effective}")?;
    writeln!(out, "# Derived:")?;
    match &config.robot.calibrated {
        Some(model) => writeln!(
            out,
            "#   robot model: calibrated, from {}",
            model.source.display()
        )?,
        None => writeln!(out, "#   robot model: nominal")?,
    }
    writeln!(out, "#   magnet pull: {:.2} N", config.cell.magnet_pull_n)?;
    writeln!(
        out,
        "#   poses per sphere: {} ({} in all)",
        config.process.sweep.len(),
        3 * config.process.sweep.len()
    )?;
    writeln!(out, "#   store: {}", config.store.path.display())?;
    if let selfcal::config::BackendConfig::Sim(sim) = &config.backend {
        writeln!(
            out,
            "#   backend.sim.realtime = {} is the dry-run's: `selfcal run` always runs the simulator in real time, at {}x the robot's pace (backend.sim.speed)",
            sim.realtime, sim.speed
        )?;
    }
    let service = &config.service;
    let or_none = |value: Option<String>| value.unwrap_or_else(|| "none".to_owned());
    writeln!(
        out,
        "#   [service], defaults filled in: listen = \"{}\", token_file = {}, autostart = {:?}, poses_per_sphere = {}, calibrate = {}, stop_timeout_s = {} s",
        service.listen,
        or_none(
            service
                .token_file
                .as_ref()
                .map(|p| format!("\"{}\"", p.display()))
        ),
        format!("{:?}", service.autostart).to_lowercase(),
        or_none(service.poses_per_sphere.map(|n| n.to_string())).replace("none", "all"),
        service.calibrate,
        service.stop_timeout_s
    )?;
    writeln!(
        out,
        "#   [service.realtime], defaults filled in: priority = {}, lock_memory = {}, cpu = {}",
        service.realtime.priority,
        service.realtime.lock_memory,
        or_none(service.realtime.cpu.map(|c| c.to_string()))
    )?;
    Ok(ExitCode::SUCCESS)
}

fn load_or_default(config: Option<&Path>) -> Result<Config> {
    Ok(match config {
        Some(path) => Config::load(path)?,
        None => {
            Config::paper_default().with_context(|| format!("loading {DEFAULT_CONFIG_NAME}"))?
        }
    })
}

fn print_pose(out: &mut impl Write, label: &str, pose: &Pose) -> std::io::Result<()> {
    let p = pose.translation.vector;
    let (roll, pitch, yaw) = pose.rotation.euler_angles();
    writeln!(
        out,
        "{label}: x {:.6} y {:.6} z {:.6} mm, roll {:.6} pitch {:.6} yaw {:.6} deg",
        p.x,
        p.y,
        p.z,
        roll.to_degrees(),
        pitch.to_degrees(),
        yaw.to_degrees()
    )
}

fn model_fk(out: &mut impl Write, joints_deg: &[f64], config: Option<&Path>) -> Result<ExitCode> {
    let config = load_or_default(config)?;
    let model = config.robot_model();
    let Ok(joints) = <[f64; JOINTS]>::try_from(joints_deg) else {
        bail!(
            "--joints-deg needs {JOINTS} values, got {}",
            joints_deg.len()
        );
    };
    if let Some((k, bad)) = joints
        .iter()
        .enumerate()
        .find(|(_, x)| !(x.is_finite() && x.abs() <= 360.0))
    {
        bail!(
            "--joints-deg: joint {} is {bad}: each joint must be a finite angle within +/-360 deg",
            k + 1
        );
    }
    let q = JointVector::from(joints.map(f64::to_radians));
    if let Some(v) = model.limits.position_violation(&q) {
        writeln!(
            out,
            "warning: joint {} at {:.3} deg is outside its limit of +/-{:.3} deg",
            v.joint,
            v.value.to_degrees(),
            v.limit.to_degrees()
        )?;
    }
    print_pose(out, "flange (world)", &model.flange(&q))?;
    print_pose(out, "TCP (world)", &model.tcp(&q))?;
    match model.arm_angle(&q) {
        Ok((psi, arm)) => writeln!(
            out,
            "arm angle: {:.6} deg, configuration {}",
            psi.to_degrees(),
            describe(arm)
        )?,
        Err(error) => writeln!(out, "arm angle: undefined ({error})")?,
    }
    Ok(ExitCode::SUCCESS)
}

fn model_ik(
    out: &mut impl Write,
    tcp: &[f64],
    arm_angle_deg: f64,
    config: Option<&Path>,
) -> Result<ExitCode> {
    let config = load_or_default(config)?;
    let model = config.robot_model();
    let &[x, y, z, roll, pitch, yaw] = tcp else {
        bail!(
            "--tcp needs 6 values (x, y, z, roll, pitch, yaw), got {}",
            tcp.len()
        );
    };
    if let Some(bad) = tcp.iter().chain([&arm_angle_deg]).find(|v| !v.is_finite()) {
        bail!("--tcp and --arm-angle-deg must be finite numbers, got {bad}");
    }
    let target = Pose::from_parts(
        Translation3::new(x, y, z),
        Rotation3::from_euler_angles(roll.to_radians(), pitch.to_radians(), yaw.to_radians()),
    );
    let psi = arm_angle_deg.to_radians();
    let mut found = 0;
    for arm in ArmConfig::ALL {
        match model.inverse(&target, psi, arm) {
            Ok(q) => {
                found += 1;
                let degrees: Vec<String> =
                    q.iter().map(|x| format!("{:.6}", x.to_degrees())).collect();
                writeln!(out, "{}: q = [{}] deg", describe(arm), degrees.join(", "))?;
            }
            Err(error) => writeln!(out, "{}: {error}", describe(arm))?,
        }
    }
    Ok(if found > 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn describe(arm: ArmConfig) -> String {
    let sign = |s: Sign| if s == Sign::Positive { '+' } else { '-' };
    format!(
        "q2{} q4{} q6{}",
        sign(arm.shoulder),
        sign(arm.elbow),
        sign(arm.wrist)
    )
}

/// Progress of a dry-run on a terminal progress bar.
struct Bar {
    bar: indicatif::ProgressBar,
    sphere: usize,
    faults: usize,
}

impl Bar {
    fn show(&self) {
        self.bar.set_message(format!(
            "sphere {} | faults {}",
            self.sphere + 1,
            self.faults
        ));
    }
}

impl selfcal::campaign::Progress for Bar {
    fn planned(&mut self, poses: usize, finished: usize) {
        self.bar.set_length(poses as u64);
        self.bar.set_position(finished as u64);
    }
    fn sphere_started(&mut self, sphere: usize, _poses: usize) {
        self.sphere = sphere;
        self.show();
    }
    fn pose_finished(&mut self, _key: selfcal::store::PoseKey, _recorded: bool) {
        self.bar.inc(1);
    }
    fn fault(&mut self, what: &str) {
        self.faults += 1;
        self.bar.println(format!("fault: {what}"));
        self.show();
    }
}

fn dry_run(out: &mut impl Write, args: DryRunArgs) -> Result<ExitCode> {
    use selfcal::run::dry_run::{self, DryRunOptions, VALIDATION_POSES};

    let config = load_or_default(args.config.as_deref())?;
    let folder = dry_run::campaign_folder(args.resume.as_deref(), args.out.as_deref(), &config)?;
    let options = DryRunOptions {
        config,
        poses_per_sphere: args.poses_per_sphere,
        plan: match &args.plan {
            Some(path) if !args.tracker => Some(selfcal::campaign::plan_file::read_plan(path)?),
            _ => None,
        },
        realtime: args.realtime,
        seed: args.seed,
        scenario: args.scenario.clone(),
        folder,
        opening: if args.resume.is_some() {
            selfcal::run::Opening::Resume
        } else {
            selfcal::run::Opening::New
        },
        robot: match args.backend {
            BackendArg::Sim => dry_run::RobotSide::InProcess,
            BackendArg::FriUdp | BackendArg::KukaFri => dry_run::RobotSide::Udp {
                executable: std::env::current_exe()
                    .context("cannot find this executable to start sim-robot")?,
                relay: None,
                protocol: if args.backend == BackendArg::KukaFri {
                    Protocol::KukaFri(args.fri_version)
                } else {
                    Protocol::Selfcal
                },
            },
        },
    };
    if args.tracker {
        let tracker = dry_run::TrackerOptions {
            over_grpc: args.tracker_over_grpc,
            plan: args.plan.clone(),
        };
        return dry_run_tracker(out, &options, &tracker, args.no_calibrate);
    }
    if !args.no_calibrate && args.resume.is_none() {
        options.check_calibratable()?;
    }
    let abort = selfcal::run::stop_on_signals()?;
    let bar = indicatif::ProgressBar::new(options.planned() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} poses | {msg} | ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut progress = Bar {
        bar,
        sphere: 0,
        faults: 0,
    };
    let report = dry_run::run(&options, &mut progress, abort)?;
    progress.bar.finish_and_clear();
    let s = &report.summary;
    writeln!(
        out,
        "campaign {}",
        if s.aborted {
            "aborted (decoupled and went home)"
        } else {
            "complete"
        }
    )?;
    writeln!(
        out,
        "  cell            {} ({})",
        report.scenario.description,
        match (&args.scenario, &args.resume) {
            (_, Some(_)) => "the campaign's own, stored with it".to_owned(),
            (Some(path), None) => path.display().to_string(),
            (None, None) => "the built-in real cell, sim/real-cell.toml".to_owned(),
        }
    )?;
    if let Some(previous) = report.resumed {
        use selfcal::store::CampaignStatus;
        writeln!(
            out,
            "  resumed         {}",
            match previous {
                CampaignStatus::Running =>
                    "after an interruption (the last run ended without a clean stop)",
                CampaignStatus::Aborted => "after an abort (the last run stopped safely)",
                CampaignStatus::Complete => "a complete campaign: nothing was left to record",
            }
        )?;
    }
    match &report.plan_origin {
        Some(origin) => writeln!(out, "  poses planned   {} from {origin}", s.planned)?,
        None => writeln!(out, "  poses planned   {}", s.planned)?,
    }
    writeln!(out, "  recorded        {}", s.recorded)?;
    writeln!(out, "  skipped         {}", s.skipped)?;
    writeln!(out, "  retried         {}", s.retried)?;
    writeln!(out, "  faults          {}", s.faults)?;
    writeln!(out, "  recoveries      {}", s.recoveries)?;
    writeln!(out, "  re-couplings    {}", s.recouplings)?;
    for (sphere, reason) in &s.skipped_spheres {
        writeln!(out, "  sphere {} skipped: {reason}", sphere + 1)?;
    }
    writeln!(out, "  robot time      {:.1} s", s.robot_time_s)?;
    let predicted = report.predicted.total_s();
    writeln!(
        out,
        "  predicted       {predicted:.1} s before the robot moved ({:+.1}%; faults not foreseen)",
        100.0 * (predicted / s.robot_time_s.max(1e-9) - 1.0)
    )?;
    writeln!(out, "  wall time       {:.1} s", report.wall_time_s)?;
    writeln!(out, "  speed-up        {:.0}x real time", report.speed_up())?;
    let compute = &report.stats.compute;
    writeln!(
        out,
        "  cycle compute   {compute} over {} cycles",
        compute.count()
    )?;
    if report.stats.scheduling_watched {
        let own = &report.stats.compute_uninterrupted;
        writeln!(
            out,
            "    uninterrupted {own} over {} cycles ({} cycles the host took the core away in)",
            own.count(),
            report.stats.interrupted_cycles
        )?;
    } else {
        writeln!(
            out,
            "    uninterrupted not known: the kernel does not let this thread watch its scheduling (perf events)"
        )?;
    }
    let planning = &report.stats.planning;
    writeln!(
        out,
        "  joint planning  {planning} over {} plans (beside the loop)",
        planning.count()
    )?;
    // On the virtual clock the loop never waits for the robot: there is no wake-up to time.
    if options.realtime {
        writeln!(out, "  wake jitter     {}", report.stats.jitter)?;
    }
    writeln!(
        out,
        "  lost cycles     {} (timeouts {})",
        report.stats.lost_cycles, report.stats.timeouts
    )?;
    if let Some(link) = &report.link {
        let c = &link.client;
        writeln!(
            out,
            "  link (client)   accepted {} superseded {} stale {} foreign {} corrupt {} malformed {} timeouts {} sent {} send errors {}",
            c.accepted,
            c.superseded,
            c.stale,
            c.foreign,
            c.corrupt,
            c.malformed,
            c.timeouts,
            c.sent,
            c.send_errors
        )?;
        writeln!(out, "  link (robot)    {}", link.robot_side)?;
        if let Some(p) = &link.proxy {
            writeln!(out, "  link (proxy)    {p:?}")?;
        }
    }
    writeln!(out, "  store           {}", report.store_path.display())?;
    if s.aborted {
        writeln!(
            out,
            "calibration skipped: the campaign is unfinished (finish it with --resume, then run selfcal calibrate)"
        )?;
        return Ok(ExitCode::SUCCESS);
    }
    if args.no_calibrate {
        return Ok(ExitCode::SUCCESS);
    }
    if args.resume.is_none() {
        // What `selfcal plan check` would have promised for these poses, to read beside ours.
        let plan = options.plan.clone().unwrap_or_else(|| {
            selfcal::campaign::plan_file::SweepPlan::from_grid(
                &options.config.process.sweep,
                options.poses_per_sphere,
            )
        });
        let columns = selfcal::calib::selection::design_columns(&options.config)?;
        let design = selfcal::calib::selection::Design::new(&options.config, &columns)?;
        let unmodelled = selfcal::calib::selection::UNMODELLED_ERROR_MM;
        if let Some(predicted) = design.predicted_accuracy(&plan, unmodelled) {
            writeln!(
                out,
                "  predicted fit   validation mean {:.3} mm for these poses before the robot moved (the fit's parameters {:.3} mm beside an unmodelled {unmodelled:.2} mm; a plain fit's: with the gears' errors estimated the simulated cell validates at about half)",
                predicted.mean_mm, predicted.parameters_mm
            )?;
        }
    }
    let calibration = dry_run::calibrate_and_validate(&report)?;
    writeln!(out)?;
    print_fit(out, &calibration.ours)?;
    writeln!(out)?;
    match &calibration.paper {
        Ok(paper) => print_fit_brief(out, paper)?,
        Err(e) => writeln!(out, "calibration: the paper's method failed: {e}")?,
    }
    writeln!(out)?;
    writeln!(
        out,
        "validation: the simulated laser tracker (+/-{:.0} um) at {VALIDATION_POSES} configurations spread like Table 4, on the warm arm ({})",
        report.scenario.tracker.mpe_mm * 1e3,
        calibration.measurements.display()
    )?;
    writeln!(
        out,
        "  rows share the frames the tracker measures (the simulator's true base and tool), as the paper's did; \"nominal, configured frames\" is the nominal model placed as the configuration says"
    )?;
    write!(out, "{}", calibration.validation.table)?;
    writeln!(out)?;
    match &calibration.laser {
        Ok(laser) => {
            let simulated = &laser.laser;
            writeln!(
                out,
                "laser calibration: the simulated tracker's own campaign, the arm placed at each configuration ({})",
                simulated.folder.display()
            )?;
            print_laser(
                out,
                &simulated.calibration,
                &simulated.frame_errors,
                &simulated.measurements,
                &laser.validation,
            )?
        }
        Err(e) => writeln!(out, "laser calibration: failed: {e}")?,
    }
    writeln!(out, "model  {}", calibration.ours.model_path.display())?;
    if let Ok(paper) = &calibration.paper {
        writeln!(out, "model  {}", paper.model_path.display())?;
    }
    if let Ok(laser) = &calibration.laser {
        let path = laser.laser.folder.join(pipeline::LASER_MODEL_FILE);
        writeln!(out, "model  {}", path.display())?;
    }
    let laser_plots = calibration.laser.iter().flat_map(|l| &l.plots);
    for plot in calibration
        .ours
        .plots
        .iter()
        .chain(&calibration.plots)
        .chain(laser_plots)
    {
        writeln!(out, "plot   {}", plot.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `selfcal plan tracker`: the paper's tracker plan for the cell, as a file.
/// The sphere plan's reach on `config`'s cell, printed: `true` when every pose is reachable.
fn print_plan_reach(
    out: &mut impl Write,
    config: &selfcal::config::Config,
    plan: &selfcal::campaign::plan_file::SweepPlan,
    unmodelled_mm: f64,
) -> Result<bool> {
    let planned_of = |plan: &selfcal::campaign::plan_file::SweepPlan| {
        let mut settings = selfcal::campaign::CampaignSettings::from_config(config);
        settings.plan = Some(plan.clone());
        selfcal::campaign::Plan::compute(settings).map(|(planned, _)| planned)
    };
    let planned = planned_of(plan)?;
    let unreachable = planned.unreachable();
    let time = planned.robot_time();
    let per_sphere = plan.spheres.each_ref().map(Vec::len);
    writeln!(
        out,
        "{} poses (spheres 1, 2, 3: {}, {}, {}); {} the robot cannot reach, skipped before it moves",
        plan.len(),
        per_sphere[0],
        per_sphere[1],
        per_sphere[2],
        unreachable.len()
    )?;
    writeln!(
        out,
        "predicted robot time {:.1} s ({:.1} min): joint moves {:.1} s, {} coupled moves {:.1} s, recording {:.1} s, contact, settle and pull-off {:.1} s, {} re-couplings {:.1} s; faults not foreseen",
        time.total_s(),
        time.total_s() / 60.0,
        time.joint_moves_s,
        time.coupled_moves,
        time.coupled_moves_s,
        time.recording_s,
        time.overhead_s,
        time.recouplings,
        time.recoupling_s
    )?;
    if let Some(hold) = plan.record_hold_s {
        writeln!(
            out,
            "each pose recorded {hold} s (the plan's record_hold_s; the configuration's {} s)",
            config.process.record_hold_s
        )?;
    }
    for (key, reason) in &unreachable {
        writeln!(
            out,
            "  sphere {} pose_index {}: {reason}",
            key.sphere + 1,
            key.index
        )?;
    }
    let columns = selfcal::calib::selection::design_columns(config)?;
    let design = selfcal::calib::selection::Design::new(config, &columns)?;
    let whole = selfcal::campaign::plan_file::SweepPlan::from_grid(&config.process.sweep, None);
    writeln!(
        out,
        "information {:.1} nats on the {} parameters of the configured method (log-determinant of their covariance, prior over posterior; the configured grid's whole: {:.1})",
        design.information_of_plan(plan),
        columns.len(),
        design.information_of_plan(&whole)
    )?;
    let accuracy = |plan| {
        design
            .predicted_accuracy(plan, unmodelled_mm)
            .ok_or_else(|| anyhow::anyhow!("the plan's poses leave the fit's parameters unknown"))
    };
    let (ours, grid) = (accuracy(plan)?, accuracy(&whole)?);
    writeln!(
        out,
        "predicted accuracy: validation mean {:.3} mm (the fit's parameters {:.3} mm beside the cell's unmodelled {:.3} mm, --unmodelled-error-mm)",
        ours.mean_mm, ours.parameters_mm, ours.unmodelled_mm
    )?;
    writeln!(
        out,
        "the configured grid's whole, for comparison: {} poses, predicted robot time {:.1} min, validation mean {:.3} mm",
        whole.len(),
        planned_of(&whole)?.robot_time().total_s() / 60.0,
        grid.mean_mm
    )?;
    Ok(unreachable.is_empty())
}

/// How `plan spheres` chooses its poses (its options exclude one another).
enum SphereBudget {
    /// The grid, or this many a sphere spread over it.
    Grid(Option<usize>),
    Optimal(usize),
    Minutes(f64),
    Factorial(FactorialArg),
}

impl SphereBudget {
    fn of(
        poses_per_sphere: Option<usize>,
        optimal: Option<usize>,
        minutes: Option<f64>,
        factorial: Option<FactorialArg>,
    ) -> Self {
        match (optimal, minutes, factorial) {
            (_, _, Some(fraction)) => Self::Factorial(fraction),
            (_, Some(minutes), None) => Self::Minutes(minutes),
            (Some(count), None, None) => Self::Optimal(count),
            (None, None, None) => Self::Grid(poses_per_sphere),
        }
    }
}

fn plan_spheres(
    out: &mut impl Write,
    path: &Path,
    config: Option<&Path>,
    budget: SphereBudget,
    unmodelled_mm: f64,
    record_hold_s: Option<f64>,
) -> Result<ExitCode> {
    use selfcal::calib::selection;
    let config = load_or_default(config)?;
    let plan = match budget {
        SphereBudget::Factorial(fraction) => selection::factorial(
            &config,
            match fraction {
                FactorialArg::Whole => selection::Fraction::Whole,
                FactorialArg::TwoThirds => selection::Fraction::TwoThirds,
                FactorialArg::Third => selection::Fraction::Third,
            },
        )?,
        SphereBudget::Minutes(minutes) => {
            if !(minutes.is_finite() && minutes > 0.0) {
                anyhow::bail!("--minutes {minutes}: give a robot-time budget above 0");
            }
            let minimum = selfcal::run::MIN_POSES_TO_CALIBRATE;
            match selfcal::campaign::estimate::largest_spread_within(
                &config,
                60.0 * minutes,
                minimum,
                record_hold_s,
            )? {
                Some((plan, _)) => plan,
                None => anyhow::bail!(
                    "--minutes {minutes}: even {minimum} poses a sphere take longer; give more time"
                ),
            }
        }
        SphereBudget::Optimal(count) => {
            let started = std::time::Instant::now();
            let columns = selection::design_columns(&config)?;
            let chosen = selection::select(
                &config,
                &columns,
                count,
                selfcal::run::MIN_POSES_TO_CALIBRATE,
            )?;
            writeln!(
                out,
                "chose {} of {} reachable poses for {} parameters in {:.1} s: information {:.1} nats on the parameters (log-determinant of their covariance, prior over posterior)",
                chosen.plan.len(),
                chosen.candidates.iter().sum::<usize>(),
                chosen.columns.len(),
                started.elapsed().as_secs_f64(),
                chosen.information
            )?;
            chosen.plan
        }
        SphereBudget::Grid(poses_per_sphere) => {
            selfcal::run::check_poses_per_sphere(poses_per_sphere, &config)?;
            selfcal::campaign::plan_file::SweepPlan::from_grid(
                &config.process.sweep,
                poses_per_sphere,
            )
        }
    }
    .with_record_hold_s(record_hold_s)?;
    selfcal::campaign::plan_file::write_plan(path, &plan)?;
    write!(out, "wrote {}: ", path.display())?;
    print_plan_reach(out, &config, &plan, unmodelled_mm)?;
    Ok(ExitCode::SUCCESS)
}

fn plan_check(
    out: &mut impl Write,
    path: &Path,
    config: Option<&Path>,
    unmodelled_mm: f64,
) -> Result<ExitCode> {
    let config = load_or_default(config)?;
    let plan = selfcal::campaign::plan_file::read_plan(path)?;
    write!(out, "{}: ", path.display())?;
    Ok(if print_plan_reach(out, &config, &plan, unmodelled_mm)? {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn plan_tracker(
    out: &mut impl Write,
    path: &Path,
    config: Option<&Path>,
    seed: Option<u64>,
) -> Result<ExitCode> {
    let config = load_or_default(config)?;
    let seed = seed.unwrap_or_else(|| config.backend.simulator_seed());
    let plan = selfcal::calib::laser::TrackerPlan::paper(
        &config.nominal_model(),
        seed ^ pipeline::LASER_PLAN_STREAM,
    );
    selfcal::calib::plan_file::write_plan(path, &plan)?;
    let arc_points: usize = plan.arcs.iter().map(|a| a.configurations.len()).sum();
    writeln!(
        out,
        "wrote {}: {arc_points} configurations on {} arcs and {} for the laser calibration",
        path.display(),
        plan.arcs.len(),
        plan.calibration.len()
    )?;
    Ok(ExitCode::SUCCESS)
}

/// `dry-run --tracker`: the tracker campaign through the simulated robot, then the laser
/// calibration from its store, validated on the simulated tracker's 125 configurations.
fn dry_run_tracker(
    out: &mut impl Write,
    options: &selfcal::run::dry_run::DryRunOptions,
    tracker: &selfcal::run::dry_run::TrackerOptions,
    no_calibrate: bool,
) -> Result<ExitCode> {
    use selfcal::run::dry_run::{self, VALIDATION_POSES};

    let abort = selfcal::run::stop_on_signals()?;
    let report = dry_run::run_tracker(options, tracker, &mut selfcal::campaign::Quiet, abort)?;
    let s = &report.summary;
    writeln!(
        out,
        "tracker campaign {}",
        if s.aborted {
            "aborted (went home)"
        } else {
            "complete"
        }
    )?;
    writeln!(out, "  cell            {}", report.scenario.description)?;
    if tracker.over_grpc {
        writeln!(
            out,
            "  tracker         the simulated tracker over the tracker service on loopback"
        )?;
    }
    writeln!(
        out,
        "  points          {} planned, {} measured here, {} skipped, {} faults",
        s.planned, s.recorded, s.skipped, s.faults
    )?;
    writeln!(
        out,
        "  robot time      {:.1} s, wall {:.1} s ({:.0}x)",
        s.robot_time_s,
        report.wall_time_s,
        s.robot_time_s / report.wall_time_s.max(1e-9)
    )?;
    writeln!(out, "  store           {}", report.store_path.display())?;
    if s.aborted || no_calibrate {
        return Ok(ExitCode::SUCCESS);
    }
    let config = &options.config;
    let (calibration, errors, measured) = dry_run::laser_from_tracker_store(&report, config)?;
    let cell = selfcal::sim::Cell::new(config, &report.scenario, report.seed);
    let validation_measurements = selfcal::calib::validate::simulated_measurements(
        cell,
        report.scenario.clone(),
        VALIDATION_POSES,
        report.seed,
    )?;
    let (validation, plots) = pipeline::validate_in_arc_frames(
        config,
        &calibration,
        &[],
        &validation_measurements,
        pipeline::OURS,
        &options.folder.join(pipeline::PLOTS_FOLDER),
    )?;
    writeln!(out)?;
    writeln!(
        out,
        "laser calibration: from the tracker campaign's store, validated at {VALIDATION_POSES} configurations spread like Table 4"
    )?;
    print_laser(out, &calibration, &errors, &measured, &validation)?;
    let model_path = options.folder.join(pipeline::LASER_MODEL_FILE);
    selfcal::calib::model_file::write_laser(&model_path, &calibration)?;
    writeln!(out, "model  {}", model_path.display())?;
    for plot in plots {
        writeln!(out, "plot   {}", plot.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The dry-run's laser calibration: the frames from the arcs against the truth, the fit, and
/// Table 5 in the arcs' frames.
fn print_laser(
    out: &mut impl Write,
    calibration: &selfcal::calib::laser::LaserCalibration,
    errors: &selfcal::calib::laser::FrameErrors,
    measured: &selfcal::calib::laser::TrackerMeasurements,
    validation: &pipeline::Validation,
) -> Result<()> {
    let frames = &calibration.frames;
    let sigma = &calibration.uncertainty;
    let arcs = &measured.arcs;
    let arc_points: usize = arcs.iter().map(|a| a.measurements.len()).sum();
    writeln!(
        out,
        "  measurements    {arc_points} on {} arcs (joints 1, 2 for the base; 5, 6, 7 for the tool), {} configurations spread like Table 3",
        arcs.len(),
        measured.calibration.len(),
    )?;
    let row = |v: &nalgebra::Vector3<f64>, scale: f64| {
        format!(
            "[{:+.4}, {:+.4}, {:+.4}]",
            v.x * scale,
            v.y * scale,
            v.z * scale
        )
    };
    let base = calibration.placement.base;
    writeln!(
        out,
        "  base            origin {} mm +/- {} ; rotation {} deg +/- {}",
        row(&base.translation.vector, 1.0),
        row(&sigma.base_translation_mm, 1.0),
        row(&base.rotation.scaled_axis(), 1f64.to_degrees()),
        row(&sigma.base_rotation_rad, 1f64.to_degrees()),
    )?;
    writeln!(
        out,
        "  tool            {} mm +/- {} (flange frame, {} bootstrap redraws)",
        row(&calibration.placement.tool, 1.0),
        row(&sigma.tool_mm, 1.0),
        sigma.replicates
    )?;
    writeln!(
        out,
        "  against truth   base {} mm, {} deg; tool {} mm: at most {:.1} sigma",
        row(&errors.base_translation_mm, 1.0),
        row(&errors.base_rotation_rad, 1f64.to_degrees()),
        row(&errors.tool_mm, 1.0),
        errors.worst_sigmas(sigma)
    )?;
    let circles: Vec<String> = frames
        .circles
        .iter()
        .map(|(j, c)| {
            format!(
                "joint {} r {:.0} mm rms {:.0} um",
                j + 1,
                c.radius,
                c.rms_mm * 1e3
            )
        })
        .collect();
    writeln!(
        out,
        "  arcs            {}; axes 1-2 miss by {:.1} um, 5-6-7 by {:.1} um",
        circles.join(", "),
        frames.shoulder_miss_mm * 1e3,
        frames.wrist_miss_mm * 1e3
    )?;
    let fit = &calibration.fit;
    writeln!(
        out,
        "  fit             {} unknowns by Levenberg-Marquardt ({}): rms {:.3} -> {:.3} mm, max {:.3} mm, condition {:.2e}, {} evaluations, {:.0} ms",
        fit.columns.len(),
        fit.reasons.first().map_or("", String::as_str),
        fit.initial_rms_mm,
        fit.rms_mm,
        fit.max_mm,
        fit.condition,
        fit.evaluations,
        fit.wall_time_s * 1e3
    )?;
    writeln!(
        out,
        "Table 5 in the frames from the tracker's arcs (the paper's control variables: each chain gets the base and tool the arcs give it):"
    )?;
    write!(out, "{}", validation.table)?;
    if let (Some(l), Some(s)) = (
        validation.table.get(pipeline::LASER),
        validation.table.get(pipeline::OURS),
    ) {
        writeln!(
            out,
            "  laser / sphere (ours): mean {:.3} / {:.3} mm ({:+.1}%), max {:.3} / {:.3} mm (the paper: 0.645 / 0.677, 0.932 / 0.990)",
            l.mean,
            s.mean,
            100.0 * (l.mean / s.mean - 1.0),
            l.max,
            s.max
        )?;
    }
    Ok(())
}

fn sim_robot(out: &mut impl Write, args: SimRobotArgs) -> Result<ExitCode> {
    use selfcal::run::robot_process::{LISTENING, STOPPED};
    use selfcal::run::sim_robot::{self, SimRobotOptions};

    let options = SimRobotOptions {
        config: load_or_default(args.config.as_deref())?,
        scenario: args.scenario,
        seed: args.seed,
        listen: args.listen,
        peer: args.peer,
        max_missed: args.max_missed,
        protocol: match args.protocol {
            ProtocolArg::Selfcal => Protocol::Selfcal,
            ProtocolArg::KukaFri => Protocol::KukaFri(args.fri_version),
        },
    };
    let mut server = sim_robot::bind(&options)?;
    let stop = selfcal::run::stop_on_signals()?;
    if args.stop_on_stdin_close {
        sim_robot::stop_when_stdin_closes(std::sync::Arc::clone(&stop));
    }
    writeln!(
        out,
        "{LISTENING}{} period {}",
        server.local_addr()?,
        server.simulator().cell().step_s
    )?;
    out.flush()?;
    server.serve(&stop)?;
    writeln!(out, "{STOPPED}{}", server.stats())?;
    Ok(ExitCode::SUCCESS)
}

fn print_fit(out: &mut impl Write, calibration: &pipeline::StoreCalibration) -> Result<()> {
    use selfcal::model::jacobian::{parameter_name, parameter_unit};
    let fit = &calibration.fit;
    let per_sphere = calibration.set.per_sphere();
    writeln!(
        out,
        "calibration: {} ({}, {} poses: {} / {} / {} per sphere)",
        calibration.method.name.label(),
        fit.solver.name(),
        fit.poses,
        per_sphere[0],
        per_sphere[1],
        per_sphere[2]
    )?;
    writeln!(
        out,
        "  unknowns        {} and the world's orientation:",
        fit.columns.len()
    )?;
    for reason in &calibration.unknowns.reasons {
        writeln!(out, "                  - {reason}")?;
    }
    if let Some(prior) = &calibration.method.options.prior {
        writeln!(
            out,
            "  prior           each change within its tolerance unless the poses say otherwise: lengths {} mm, axis offsets {} mm, angles {:.3} deg, compliances {:.1e} rad/Nm, gear errors {:.1e} rad (one sigma)",
            prior.length_mm,
            prior.offset_mm,
            prior.angle_rad.to_degrees(),
            prior.compliance_rad_per_nm,
            prior.gear_rad
        )?;
    }
    writeln!(
        out,
        "  fit             Eq. 11 fitness {:.6e} mm^2 (nominal {:.6e}), {} evaluations, {:.3} s: {}",
        fit.fitness, fit.initial_fitness, fit.evaluations, fit.wall_time_s, fit.termination
    )?;
    writeln!(
        out,
        "  residuals       RMS {:.2} um from the sphere centres; sphere distances off by {:+.2} / {:+.2} / {:+.2} um",
        fit.rms_deviation() * 1e3,
        fit.distance_errors[0] * 1e3,
        fit.distance_errors[1] * 1e3,
        fit.distance_errors[2] * 1e3
    )?;
    if let Some(considered) = fit.considered {
        writeln!(
            out,
            "  considered      gear and soft-zone errors estimated beside the parameters: {:.2} of the plain fit's {:.2} um (per axis) left, {}",
            considered.left_mm * 1e3,
            considered.plain_mm * 1e3,
            if considered.kept {
                "the estimate kept (the sphere distances are read with it)"
            } else {
                "too much: the plain fit kept"
            }
        )?;
    }
    if let Some(h) = &calibration.holdout {
        writeln!(
            out,
            "  held out        {} folds: poses the fit did not see are {:.1} um (RMS) from their spheres (nominal model: {:.1} um): the accuracy to expect at the spheres without a tracker",
            h.folds,
            h.calibrated_rms_mm * 1e3,
            h.nominal_rms_mm * 1e3
        )?;
    }
    writeln!(
        out,
        "  identification  rank {} of {} unknowns, condition number {:.3e}",
        fit.rank,
        fit.columns.len() + 3,
        fit.condition
    )?;
    writeln!(out, "  outliers        {}", fit.outliers.len())?;
    for outlier in &fit.outliers {
        writeln!(
            out,
            "    sphere {} pose {}: {:.1} um from the centre ({:.1} robust sigmas)",
            outlier.key.sphere + 1,
            outlier.key.index,
            outlier.deviation_mm * 1e3,
            outlier.sigmas
        )?;
    }
    let residuals = calibration.registration.residuals_mm;
    writeln!(
        out,
        "  base frame      registered to Table 1, residuals {:.2} / {:.2} / {:.2} um",
        residuals[0] * 1e3,
        residuals[1] * 1e3,
        residuals[2] * 1e3
    )?;
    writeln!(out, "  parameter              value  unit     std dev")?;
    for (k, (&column, &value)) in fit.columns.iter().zip(&fit.values).enumerate() {
        let unit = parameter_unit(column);
        let std = match &fit.std_devs {
            Some(d) => format!("{:.3e}", d[k]),
            None => "(not converged)".to_owned(),
        };
        writeln!(
            out,
            "  {:<13} {value:>16.9}  {unit:<7} {std}",
            parameter_name(column)
        )?;
    }
    for warning in &calibration.warnings {
        writeln!(out, "  warning: {warning}")?;
    }
    Ok(())
}

/// One line on a second calibration beside the first.
fn print_fit_brief(out: &mut impl Write, calibration: &pipeline::StoreCalibration) -> Result<()> {
    let fit = &calibration.fit;
    let per_sphere = calibration.set.per_sphere();
    writeln!(
        out,
        "calibration: {} ({}, {} unknowns, {} poses: {} / {} / {} per sphere): Eq. 11 fitness {:.6e} mm^2, {} evaluations, {:.3} s: {}",
        calibration.method.name.label(),
        fit.solver.name(),
        fit.columns.len(),
        fit.poses,
        per_sphere[0],
        per_sphere[1],
        per_sphere[2],
        fit.fitness,
        fit.evaluations,
        fit.wall_time_s,
        fit.termination
    )?;
    for warning in &calibration.warnings {
        writeln!(out, "  warning: {warning}")?;
    }
    Ok(())
}

fn calibrate(out: &mut impl Write, args: CalibrateArgs) -> Result<ExitCode> {
    use selfcal::calib::fit::{Loss, Solver};
    use selfcal::calib::method::MethodRequest;
    let config = args.config.as_deref().map(Config::load).transpose()?;
    let request = MethodRequest {
        ours_solvers: match (args.method, args.solver) {
            (MethodArg::Paper, _) => Vec::new(),
            (_, SolverArg::Lm) => vec![Solver::LevenbergMarquardt],
            (_, SolverArg::NelderMead) => vec![Solver::NelderMead],
            (_, SolverArg::Both) => vec![Solver::LevenbergMarquardt, Solver::NelderMead],
        },
        loss: match args.loss {
            LossArg::Huber => Loss::Huber,
            LossArg::Squared => Loss::Squared,
        },
        sample_per_sphere: args.sample_per_sphere.map(|n| n as usize),
        paper: args.method != MethodArg::Ours,
    };
    // The fits asked for, from the campaign's configuration (or the one given).
    let methods = |config: &Config| request.methods(&config.calibration);
    let job =
        pipeline::calibrate_folder(&args.store, config, methods, args.measurements.as_deref())?;
    for (k, calibration) in job.calibrations.iter().enumerate() {
        print_fit(out, calibration)?;
        writeln!(out, "model  {}", calibration.model_path.display())?;
        if k == 0 {
            writeln!(out, "model  {}", job.model_path.display())?;
        }
        for plot in &calibration.plots {
            writeln!(out, "plot   {}", plot.display())?;
        }
        writeln!(out)?;
    }
    if let Some(validation) = &job.validation {
        writeln!(
            out,
            "validation against {} ({} measurements; the nominal and calibrated chains share the configured base and tool)",
            validation.path.display(),
            validation.count
        )?;
        write!(out, "{}", validation.validation.table)?;
        for plot in &validation.plots {
            writeln!(out, "plot   {}", plot.display())?;
        }
        if let Some(refusal) = &validation.refusal {
            bail!("{refusal}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn identify(
    out: &mut impl Write,
    store: Option<&Path>,
    config: Option<&Path>,
    configurations: usize,
) -> Result<ExitCode> {
    let config = config.map(Config::load).transpose()?;
    let report = pipeline::identify(store, config, configurations)?;
    for tool in &report.algorithm1 {
        let result = &tool.result;
        writeln!(
            out,
            "Algorithm 1, {} Halton configurations, {}: rank {} of {}, condition {:.4e} -> {:.4e}; redundant: {}",
            report.configurations,
            tool.tool,
            result.rank,
            report.candidates,
            result.initial_condition,
            result.condition,
            match result.redundant_names() {
                names if names.is_empty() => "none".to_owned(),
                names => names.join(", "),
            }
        )?;
    }
    let per_sphere = report.per_sphere;
    writeln!(
        out,
        "\nrelative-distance identification Jacobian of {} {} poses ({} / {} / {} per sphere), the paper's 21 parameters and the world's rotation:",
        report.poses,
        if report.recorded {
            "recorded"
        } else {
            "planned"
        },
        per_sphere[0],
        per_sphere[1],
        per_sphere[2]
    )?;
    write!(out, "{}", report.observability)?;
    Ok(ExitCode::SUCCESS)
}

fn validate(
    out: &mut impl Write,
    model: &Path,
    measurements: &Path,
    config: Option<&Path>,
) -> Result<ExitCode> {
    let config = load_or_default(config)?;
    let model = selfcal::config::CalibratedModel::load(model)?;
    let measurements = selfcal::calib::validate::read_measurements(measurements)?;
    let validation =
        pipeline::validate_models(&config, &config.nominal_model(), &model, &measurements);
    write!(out, "{}", validation.table)?;
    Ok(ExitCode::SUCCESS)
}
