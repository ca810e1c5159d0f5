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
    /// The full paper campaign against the built-in simulator, then calibration and validation.
    DryRun,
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
        Command::DryRun => not_yet("dry-run", 5),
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
