//! `selfcal ctl`: the command-line client of the cell's API.

use std::io::Write;
use std::path::Path;

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use super::proto::cell_client::CellClient;
use super::proto::{
    AbortCampaignRequest, CampaignKind, DaemonState, GetCalibrationRequest, GetStatusRequest,
    JointConfiguration, PlanPose, PoseRecord, StartCampaignRequest, Status, StreamPosesRequest,
    TrackerPlanGroup,
};

impl From<tonic::Status> for ClientError {
    fn from(status: tonic::Status) -> Self {
        Self::Call(status)
    }
}

/// A gRPC status code by its name in the protocol (`NOT_FOUND`), as grpcurl and the docs
/// write it.
fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code;
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("cannot reach the daemon at {address}: {message}; is `selfcal run` running there?")]
    Connect { address: String, message: String },
    /// Not a `source`: the status's own text would repeat the message after it.
    #[error("the daemon refused ({}): {}", code_name(.0.code()), .0.message())]
    Call(tonic::Status),
    #[error(
        "the connection to the daemon was lost ({0}): it was killed, or the network failed; its last status is above"
    )]
    Lost(String),
    #[error("cannot read the token file {path}: {reason}")]
    Token { path: String, reason: String },
    #[error("cannot start the client: {0}")]
    Runtime(std::io::Error),
    #[error("cannot write the output: {0}")]
    Output(std::io::Error),
    #[error(transparent)]
    Plan(#[from] crate::campaign::plan_file::PlanError),
    #[error(transparent)]
    TrackerPlan(#[from] crate::calib::CalibError),
}

/// Adds `authorization: Bearer <token>` to every call when there is a token.
#[derive(Clone)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    pub fn new(token: Option<&str>) -> Result<Self, ClientError> {
        token
            .map(|t| {
                format!("Bearer {t}")
                    .parse::<MetadataValue<Ascii>>()
                    .map_err(|e| ClientError::Token {
                        path: "(token)".into(),
                        reason: format!("not usable in a header: {e}"),
                    })
            })
            .transpose()
            .map(Self)
    }

    /// The token from the first line of `path`.
    pub fn from_file(path: &Path) -> Result<Self, ClientError> {
        let token = super::shared::read_token(path).map_err(|e| ClientError::Token {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::new(Some(&token))
    }
}

impl Interceptor for BearerToken {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(value) = &self.0 {
            request
                .metadata_mut()
                .insert("authorization", value.clone());
        }
        Ok(request)
    }
}

pub type Client = CellClient<InterceptedService<Channel, BearerToken>>;

/// Largest message the client takes (a pose with 10 s of samples is about 3 MB).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// `host:port` is what a user types; the channel wants a URI.
fn endpoint_uri(address: &str) -> String {
    if address.contains("://") {
        address.to_owned()
    } else {
        format!("http://{address}")
    }
}

/// What `ctl start --poses-per-sphere N` says when the daemon resumed instead: the resumed
/// campaign keeps its own sweep.
fn resume_note(resumed: bool, asked: Option<u32>) -> Option<String> {
    asked.filter(|_| resumed).map(|asked| {
        format!(
            "note: a resumed campaign keeps its own sweep; --poses-per-sphere {asked} applies to a new one (ctl start --new)"
        )
    })
}

/// A plan's poses as StartCampaign carries them.
pub fn plan_poses(plan: &crate::campaign::plan_file::SweepPlan) -> Vec<PlanPose> {
    plan.poses()
        .map(|pose| PlanPose {
            sphere: pose.sphere as u32,
            rotation_x: pose.rotation[0],
            rotation_y: pose.rotation[1],
            rotation_z: pose.rotation[2],
            arm_angle: pose.arm_angle,
        })
        .collect()
}

/// A tracker plan as StartCampaign carries it: each arc (its joint, 1-based), then the
/// calibration set (arc joint 0).
pub fn tracker_plan_groups(plan: &crate::calib::laser::TrackerPlan) -> Vec<TrackerPlanGroup> {
    let group = |arc_joint: u32, configurations: &[crate::model::JointVector]| TrackerPlanGroup {
        arc_joint,
        configurations: configurations
            .iter()
            .map(|q| JointConfiguration {
                q: q.iter().copied().collect(),
            })
            .collect(),
    };
    plan.arcs
        .iter()
        .map(|arc| group(arc.joint as u32 + 1, &arc.configurations))
        .chain((!plan.calibration.is_empty()).then(|| group(0, &plan.calibration)))
        .collect()
}

/// Connects to the daemon at `address` (`http://host:port`, or `host:port`).
pub async fn connect(address: &str, token: BearerToken) -> Result<Client, ClientError> {
    let failed = |message: String| ClientError::Connect {
        address: address.to_owned(),
        message,
    };
    let endpoint =
        Channel::from_shared(endpoint_uri(address)).map_err(|e| failed(e.to_string()))?;
    let channel = endpoint
        .connect()
        .await
        .map_err(|e| failed(e.to_string()))?;
    // A pose with its raw samples can pass tonic's default 4 MB (a long record hold).
    Ok(CellClient::with_interceptor(channel, token).max_decoding_message_size(MAX_MESSAGE_BYTES))
}

/// What `selfcal ctl` is asked to do.
#[derive(Clone, Debug, PartialEq)]
pub enum CtlCommand {
    Status,
    Start {
        new_campaign: bool,
        poses_per_sphere: Option<u32>,
        /// A sphere plan file (a tracker plan file with `tracker`), read here and pushed over
        /// the API.
        plan: Option<std::path::PathBuf>,
        /// The tracker campaign instead of the spheres'.
        tracker: bool,
    },
    Abort,
    /// Print every status change until the daemon or the user ends it.
    Watch,
    /// Print the finished poses (one JSON object a line), following a running campaign.
    Poses {
        campaign: String,
        from_sequence: u64,
        include_samples: bool,
    },
    /// Print the calibrated model file of a campaign.
    Calibration {
        campaign: String,
    },
}

/// Runs one `ctl` command against the daemon at `address`.
pub fn run(
    address: &str,
    token: BearerToken,
    command: CtlCommand,
    out: &mut dyn Write,
) -> Result<(), ClientError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(ClientError::Runtime)?;
    // A plan file that is not one is refused before the daemon is asked.
    let (plan, record_hold_s, tracker_plan) = match &command {
        CtlCommand::Start {
            plan: Some(path),
            tracker: true,
            ..
        } => {
            let plan = crate::calib::plan_file::read_plan(path)?;
            (Vec::new(), None, tracker_plan_groups(&plan))
        }
        CtlCommand::Start {
            plan: Some(path), ..
        } => {
            let plan = crate::campaign::plan_file::read_plan(path)?;
            (plan_poses(&plan), plan.record_hold_s, Vec::new())
        }
        _ => (Vec::new(), None, Vec::new()),
    };
    runtime.block_on(async {
        let mut client = connect(address, token).await?;
        let output = ClientError::Output;
        match command {
            CtlCommand::Status => {
                let status = client.get_status(GetStatusRequest {}).await?.into_inner();
                write_status(out, &status).map_err(output)?;
            }
            CtlCommand::Start {
                new_campaign,
                poses_per_sphere,
                plan: _,
                tracker,
            } => {
                let kind = if tracker {
                    CampaignKind::Tracker
                } else {
                    CampaignKind::Spheres
                };
                let reply = client
                    .start_campaign(StartCampaignRequest {
                        new_campaign,
                        poses_per_sphere: poses_per_sphere.unwrap_or(0),
                        plan,
                        record_hold_s,
                        kind: kind as i32,
                        tracker_plan,
                    })
                    .await?
                    .into_inner();
                let verb = if reply.resumed { "resumed" } else { "started" };
                let what = if tracker {
                    "tracker campaign"
                } else {
                    "campaign"
                };
                let unit = if tracker { "configurations" } else { "poses" };
                writeln!(
                    out,
                    "{what} {} {verb}: {} {unit} planned",
                    reply.campaign, reply.planned
                )
                .map_err(output)?;
                if !reply.refused_points.is_empty() {
                    writeln!(
                        out,
                        "{} refused before the robot moves (stored as skipped):",
                        reply.refused_points.len()
                    )
                    .map_err(output)?;
                }
                for refused in &reply.refused_points {
                    writeln!(
                        out,
                        "  group {} configuration {}: {}",
                        refused.group + 1,
                        refused.point + 1,
                        refused.reason
                    )
                    .map_err(output)?;
                }
                if let Some(note) = resume_note(reply.resumed, poses_per_sphere) {
                    writeln!(out, "{note}").map_err(output)?;
                }
                if !reply.refused.is_empty() {
                    writeln!(
                        out,
                        "{} refused before the robot moves (stored as skipped):",
                        reply.refused.len()
                    )
                    .map_err(output)?;
                }
                for refused in &reply.refused {
                    writeln!(
                        out,
                        "  sphere {} pose_index {}: {}",
                        refused.sphere, refused.pose_index, refused.reason
                    )
                    .map_err(output)?;
                }
            }
            CtlCommand::Abort => {
                let reply = client
                    .abort_campaign(AbortCampaignRequest {})
                    .await?
                    .into_inner();
                let message = if reply.aborting {
                    "aborting the campaign: the coupling is pulled off and the robot sent home"
                } else {
                    "no campaign is running"
                };
                writeln!(out, "{message}").map_err(output)?;
            }
            CtlCommand::Watch => {
                let mut stream = client.watch_status(GetStatusRequest {}).await?.into_inner();
                let mut stopping = false;
                let mut last = String::new();
                loop {
                    match stream.message().await {
                        Ok(Some(status)) => {
                            stopping = status.state == DaemonState::Stopping as i32;
                            let line = status_line(&status);
                            if line != last {
                                let now = crate::text::utc_timestamp(std::time::SystemTime::now());
                                writeln!(out, "{now} {line}").map_err(output)?;
                                out.flush().map_err(output)?;
                                last = line;
                            }
                        }
                        Ok(None) => break,
                        // A daemon that said it was stopping closes the watch as it exits.
                        Err(_) if stopping => break,
                        Err(status) => return Err(ClientError::Lost(status.message().to_owned())),
                    }
                }
            }
            CtlCommand::Poses {
                campaign,
                from_sequence,
                include_samples,
            } => {
                let mut stream = client
                    .stream_poses(StreamPosesRequest {
                        campaign,
                        from_sequence,
                        include_samples,
                    })
                    .await?
                    .into_inner();
                while let Some(pose) = stream.message().await? {
                    writeln!(out, "{}", pose_json(&pose)).map_err(output)?;
                }
                out.flush().map_err(output)?;
            }
            CtlCommand::Calibration { campaign } => {
                let calibration = client
                    .get_calibration(GetCalibrationRequest { campaign })
                    .await?
                    .into_inner();
                write!(out, "{}", calibration.model_toml).map_err(output)?;
            }
        }
        Ok(())
    })
}

fn state_name(state: i32) -> &'static str {
    match DaemonState::try_from(state) {
        Ok(DaemonState::Idle) => "idle",
        Ok(DaemonState::Running) => "running",
        Ok(DaemonState::Calibrating) => "calibrating",
        Ok(DaemonState::Aborting) => "aborting",
        Ok(DaemonState::Stopping) => "stopping",
        _ => "unknown",
    }
}

/// A duration as a person reads it: `45 s`, `12 min 5 s`, `2 h 3 min`.
fn duration_words(seconds: f64) -> String {
    let seconds = seconds.max(0.0).round() as u64;
    match seconds {
        0..60 => format!("{seconds} s"),
        60..3600 => format!("{} min {} s", seconds / 60, seconds % 60),
        _ => format!("{} h {} min", seconds / 3600, seconds / 60 % 60),
    }
}

fn write_status(out: &mut dyn Write, status: &Status) -> std::io::Result<()> {
    let or_none = |s: &str| {
        if s.is_empty() {
            "none".to_owned()
        } else {
            s.to_owned()
        }
    };
    writeln!(out, "state:          {}", state_name(status.state))?;
    writeln!(out, "campaign:       {}", or_none(&status.campaign))?;
    if status.kind == CampaignKind::Tracker as i32 {
        writeln!(
            out,
            "tracker:        {} measured, {} skipped of {} configurations planned",
            status.recorded, status.skipped, status.planned
        )?;
    } else {
        writeln!(
            out,
            "poses:          {} recorded, {} skipped of {} planned (last sequence {})",
            status.recorded, status.skipped, status.planned, status.last_sequence
        )?;
    }
    if status.sphere > 0 {
        writeln!(out, "sphere:         {} of 3", status.sphere)?;
    }
    if status.campaign_robot_time > 0.0 || status.remaining_robot_time > 0.0 {
        writeln!(
            out,
            "robot time:     {} so far, about {} left",
            duration_words(status.campaign_robot_time),
            duration_words(status.remaining_robot_time)
        )?;
    }
    if status.remaining_wall_time > 0.0 {
        let end = std::time::SystemTime::now()
            + std::time::Duration::from_secs_f64(status.remaining_wall_time.min(1e9));
        writeln!(
            out,
            "ETA:            {} (about {} from now)",
            crate::text::utc_timestamp(end),
            duration_words(status.remaining_wall_time)
        )?;
    }
    writeln!(out, "outcome:        {}", or_none(&status.outcome))?;
    writeln!(
        out,
        "calibrated:     {}",
        if status.calibrated { "yes" } else { "no" }
    )?;
    writeln!(out, "robot session:  {}", or_none(&status.session))?;
    writeln!(out, "robot clock:    {:.3} s", status.robot_time)?;
    writeln!(out, "control cycles: {}", status.heartbeat)?;
    if !status.last_error.is_empty() {
        writeln!(out, "last error:     {}", status.last_error)?;
    }
    Ok(())
}

/// One line of `ctl watch`: what changes when something happens (not the cycle counter or
/// the clock, which change every message).
fn status_line(status: &Status) -> String {
    let mut line = format!(
        "{} campaign={} recorded={} skipped={} planned={} sphere={} sequence={} session={}",
        state_name(status.state),
        status.campaign,
        status.recorded,
        status.skipped,
        status.planned,
        status.sphere,
        status.last_sequence,
        status.session
    );
    if !status.outcome.is_empty() {
        line.push_str(&format!(" outcome={}", status.outcome));
    }
    if !status.last_error.is_empty() {
        line.push_str(&format!(" error={:?}", status.last_error));
    }
    line
}

/// One pose as a JSON object (one line), samples included when they were asked for.
pub fn pose_json(pose: &PoseRecord) -> serde_json::Value {
    let mut value = serde_json::json!({
        "sequence": pose.sequence,
        "campaign": pose.campaign,
        "sphere": pose.sphere,
        "pose_index": pose.pose_index,
        "status": pose.status,
        "attempts": pose.attempts,
        "reason": pose.reason,
        "target_rotation_rad": pose.target_rotation,
        "arm_angle_rad": pose.arm_angle,
        "mean_q_rad": pose.mean_q,
        "std_q_rad": pose.std_q,
        "mean_torque_nm": pose.mean_torque,
    });
    if !pose.samples.is_empty()
        && let Some(fields) = value.as_object_mut()
    {
        let samples: Vec<_> = pose
            .samples
            .iter()
            .map(|s| {
                serde_json::json!({
                    "time_s": s.time, "q_rad": s.q, "torque_nm": s.torque,
                    "external_torque_nm": s.external_torque, "force_n": s.force,
                    "moment_nm": s.moment,
                })
            })
            .collect();
        fields.insert("samples".into(), samples.into());
    }
    value
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_without_a_scheme_is_taken_as_http() {
        assert_eq!(endpoint_uri("127.0.0.1:50051"), "http://127.0.0.1:50051");
        assert_eq!(endpoint_uri("http://cell:50051"), "http://cell:50051");
        assert_eq!(endpoint_uri("https://cell:443"), "https://cell:443");
    }

    #[test]
    fn a_resume_says_the_asked_sweep_applies_to_a_new_campaign_only() {
        assert!(
            resume_note(true, Some(5))
                .unwrap()
                .contains("--poses-per-sphere 5 applies to a new one")
        );
        assert_eq!(resume_note(false, Some(5)), None);
        assert_eq!(resume_note(true, None), None);
    }

    #[test]
    fn durations_read_as_a_person_says_them() {
        assert_eq!(duration_words(0.4), "0 s");
        assert_eq!(duration_words(59.4), "59 s");
        assert_eq!(duration_words(305.0), "5 min 5 s");
        assert_eq!(duration_words(4141.0), "1 h 9 min");
        assert_eq!(duration_words(-3.0), "0 s");
    }

    #[test]
    fn a_watch_line_does_not_change_with_the_cycle_counter_or_the_clock() {
        let status = Status {
            state: DaemonState::Running as i32,
            campaign: "campaign-000001".into(),
            planned: 81,
            recorded: 3,
            heartbeat: 1000,
            robot_time: 1.0,
            session: "commanding".into(),
            ..Status::default()
        };
        let later = Status {
            heartbeat: 2000,
            robot_time: 2.0,
            external_force: 3.0,
            ..status.clone()
        };
        assert_eq!(status_line(&status), status_line(&later));
        let next_pose = Status {
            recorded: 4,
            ..status.clone()
        };
        assert_ne!(status_line(&status), status_line(&next_pose));
    }
}
