//! The `selfcal` command line: one binary, one subcommand per job.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use nalgebra::{Rotation3, Translation3};
use selfcal::config::{Config, DEFAULT_CONFIG_NAME, DEFAULT_CONFIG_TOML};
use selfcal::model::{ArmConfig, JOINTS, JointVector, Pose, Sign};

#[derive(Parser)]
#[command(
    name = "selfcal",
    version,
    about = "Self-calibration of a KUKA LBR iiwa 7 R800 with a magnetic coupling and three precision spheres"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The full paper campaign against the built-in simulator, on a virtual clock by default.
    DryRun(DryRunArgs),
    /// The daemon beside a cell.
    Run {
        #[arg(long)]
        config: PathBuf,
    },
    /// The robot side of the FRI-style UDP protocol, simulated.
    SimRobot,
    /// Calibrate a kinematic model from a campaign's recordings.
    Calibrate {
        #[arg(long)]
        store: PathBuf,
    },
    /// Compare models against tracker measurements (Table 5 statistics).
    Validate {
        #[arg(long)]
        model: PathBuf,
        #[arg(long)]
        measurements: PathBuf,
    },
    /// Export recordings for other tools.
    Export,
    /// Command-line client of a running daemon.
    Ctl,
    /// Cell configuration files.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Kinematics of the configured robot, for checking poses by hand.
    #[command(subcommand)]
    Model(ModelCommand),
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
        /// Joint angles q1..q7 in degrees, comma separated.
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        joints_deg: Vec<f64>,
        /// Configuration file (default: the built-in paper cell).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Inverse kinematics: every solution for a TCP pose at an arm angle.
    Ik {
        /// TCP pose in the world frame: x, y, z [mm], roll, pitch, yaw [deg], comma separated.
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        tcp: Vec<f64>,
        /// Arm angle [deg].
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        arm_angle_deg: f64,
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let mut out = std::io::stdout().lock();
    match run(&mut out, cli.command) {
        Ok(code) => code,
        // A reader that closed the pipe (`selfcal ... | head`) has what it wanted.
        Err(error) if is_broken_pipe(&error) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}

fn is_broken_pipe(error: &anyhow::Error) -> bool {
    error
        .downcast_ref::<std::io::Error>()
        .is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe)
}

/// Exit status of a subcommand whose issue is still open.
const NOT_IMPLEMENTED: u8 = 3;

fn not_yet(what: &str, issue: u32) -> Result<ExitCode> {
    eprintln!("selfcal {what}: not implemented yet (tracked in issue {issue}); nothing was done.");
    Ok(ExitCode::from(NOT_IMPLEMENTED))
}

fn run(out: &mut impl Write, command: Command) -> Result<ExitCode> {
    match command {
        Command::DryRun(args) => dry_run(out, args),
        Command::Run { .. } => not_yet("run", 8),
        Command::SimRobot => not_yet("sim-robot", 7),
        Command::Calibrate { .. } => not_yet("calibrate", 6),
        Command::Validate { .. } => not_yet("validate", 6),
        Command::Export => not_yet("export", 8),
        Command::Ctl => not_yet("ctl", 8),
        Command::Config(ConfigCommand::Check { file }) => config_check(out, &file),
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
    use selfcal::campaign::dry_run::{self, DryRunOptions};
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;

    let config = load_or_default(args.config.as_deref())?;
    let folder = match (&args.resume, &args.out) {
        (Some(folder), _) => {
            let store = folder.join(dry_run::STORE_FILE);
            if !store.is_file() {
                bail!(
                    "--resume {}: no campaign store ({}) in that folder",
                    folder.display(),
                    store.display()
                );
            }
            folder.clone()
        }
        (None, Some(folder)) => folder.clone(),
        (None, None) => {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            config.store.path.join(format!("dry-run-{stamp}"))
        }
    };
    let options = DryRunOptions {
        config,
        poses_per_sphere: args.poses_per_sphere,
        realtime: args.realtime,
        seed: args.seed,
        scenario: args.scenario,
        folder,
    };
    let abort = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&abort))
            .context("cannot install the signal handlers")?;
    }
    let per_sphere = options
        .poses_per_sphere
        .unwrap_or(options.config.process.sweep.len())
        .min(options.config.process.sweep.len());
    let bar = indicatif::ProgressBar::new(3 * per_sphere as u64);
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
    writeln!(out, "  poses planned   {}", s.planned)?;
    writeln!(out, "  recorded        {}", s.recorded)?;
    writeln!(out, "  skipped         {}", s.skipped)?;
    writeln!(out, "  retried         {}", s.retried)?;
    writeln!(out, "  faults          {}", s.faults)?;
    writeln!(out, "  recoveries      {}", s.recoveries)?;
    for (sphere, reason) in &s.skipped_spheres {
        writeln!(out, "  sphere {} skipped: {reason}", sphere + 1)?;
    }
    writeln!(out, "  robot time      {:.1} s", s.robot_time_s)?;
    writeln!(out, "  wall time       {:.1} s", report.wall_time_s)?;
    writeln!(out, "  speed-up        {:.0}x real time", report.speed_up())?;
    let compute = &report.stats.compute;
    writeln!(
        out,
        "  cycle compute   p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us over {} cycles",
        compute.quantile(0.5) * 1e6,
        compute.quantile(0.99) * 1e6,
        compute.quantile(0.999) * 1e6,
        compute.max() * 1e6,
        compute.count()
    )?;
    let jitter = &report.stats.jitter;
    // On the virtual clock the loop never waits for the robot: there is no wake-up to time.
    if options.realtime {
        writeln!(
            out,
            "  wake jitter     p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us",
            jitter.quantile(0.5) * 1e6,
            jitter.quantile(0.99) * 1e6,
            jitter.quantile(0.999) * 1e6,
            jitter.max() * 1e6
        )?;
    }
    writeln!(
        out,
        "  lost cycles     {} (timeouts {})",
        report.stats.lost_cycles, report.stats.timeouts
    )?;
    writeln!(out, "  store           {}", report.store_path.display())?;
    writeln!(
        out,
        "calibration and validation: not implemented yet (tracked in issue 6)"
    )?;
    Ok(ExitCode::SUCCESS)
}
