//! `selfcal ctl`: the command-line client of the cell's API.

use std::io::Write;
use std::path::Path;

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use super::proto::cell_client::CellClient;
use super::proto::{
    AbortCampaignRequest, DaemonState, GetCalibrationRequest, GetStatusRequest, PoseRecord,
    StartCampaignRequest, Status, StreamPosesRequest,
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

/// Connects to the daemon at `address` (`http://host:port`).
pub async fn connect(address: &str, token: BearerToken) -> Result<Client, ClientError> {
    let failed = |message: String| ClientError::Connect {
        address: address.to_owned(),
        message,
    };
    // `host:port` is what a user types; the channel wants a URI.
    let uri = if address.contains("://") {
        address.to_owned()
    } else {
        format!("http://{address}")
    };
    let endpoint = Channel::from_shared(uri).map_err(|e| failed(e.to_string()))?;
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
            } => {
                let reply = client
                    .start_campaign(StartCampaignRequest {
                        new_campaign,
                        poses_per_sphere: poses_per_sphere.unwrap_or(0),
                    })
                    .await?
                    .into_inner();
                let verb = if reply.resumed { "resumed" } else { "started" };
                writeln!(out, "campaign {} {verb}", reply.campaign).map_err(output)?;
                if reply.resumed && let Some(asked) = poses_per_sphere {
                    writeln!(
                        out,
                        "note: a resumed campaign keeps its own sweep; --poses-per-sphere {asked} applies to a new one (ctl start --new)"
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
                loop {
                    match stream.message().await {
                        Ok(Some(status)) => {
                            stopping = status.state == DaemonState::Stopping as i32;
                            writeln!(out, "{}", status_line(&status)).map_err(output)?;
                            out.flush().map_err(output)?;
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
    writeln!(
        out,
        "poses:          {} recorded, {} skipped of {} planned (last sequence {})",
        status.recorded, status.skipped, status.planned, status.last_sequence
    )?;
    if status.sphere > 0 {
        writeln!(out, "sphere:         {}", status.sphere)?;
    }
    writeln!(out, "outcome:        {}", or_none(&status.outcome))?;
    writeln!(
        out,
        "calibrated:     {}",
        if status.calibrated { "yes" } else { "no" }
    )?;
    writeln!(out, "robot session:  {}", or_none(&status.session))?;
    writeln!(out, "control cycles: {}", status.heartbeat)?;
    if !status.last_error.is_empty() {
        writeln!(out, "last error:     {}", status.last_error)?;
    }
    Ok(())
}

fn status_line(status: &Status) -> String {
    let mut line = format!(
        "{} campaign={} recorded={} skipped={} planned={} sphere={} sequence={} cycles={}",
        state_name(status.state),
        status.campaign,
        status.recorded,
        status.skipped,
        status.planned,
        status.sphere,
        status.last_sequence,
        status.heartbeat
    );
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
