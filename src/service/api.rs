//! The cell's gRPC API (`proto/selfcal.proto`), served with tonic.
//!
//! Pose streams read the campaign's store read-only, from the subscriber's sequence number on,
//! and then follow it as poses commit: what a subscriber receives is always what the store
//! holds, in its order, so a reconnect with the last sequence + 1 misses nothing and repeats
//! nothing, whether it was away a second or the daemon restarted.

use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_stream::Stream;
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::{Request, Response, Status as RpcStatus};

use super::notify;
use super::proto::cell_server::{Cell, CellServer};
use super::proto::{
    AbortCampaignReply, AbortCampaignRequest, Calibration, CampaignKind, GetCalibrationRequest,
    GetStatusRequest, PlanPose, PoseRecord, RefusedPoint, RefusedPose, Sample as WireSample,
    StartCampaignReply, StartCampaignRequest, Status, StreamPosesRequest,
};
use super::shared::{ServiceError, Shared, StartError, StartRequest, TrackerStart};
use crate::calib::pipeline::{LASER_MODEL_FILE, MODEL_FILE, REJECTED_MODEL_FILE};
use crate::calib::plan_file::{PlanGroup, plan_from_groups};
use crate::campaign::plan_file::{self, SweepPlan};
use crate::config::TrackerConfig;
use crate::control::Sample;
use crate::store::STORE_FILE;
use crate::store::{FinishedPose, MAX_SEQUENCE, Store};

/// Poses read from the store per query while catching up.
const BATCH: usize = 64;
/// Pose streams open at once (each holds a thread and a read connection).
const MAX_POSE_STREAMS: usize = 16;
/// How often a caught-up pose stream looks for new poses.
const FOLLOW_PERIOD: Duration = Duration::from_millis(50);
/// Least time between two status messages of a watch.
const WATCH_MIN_PERIOD: Duration = Duration::from_millis(50);
/// A watch repeats the status this often even when nothing changed (the heartbeat moves).
const WATCH_REFRESH: Duration = Duration::from_secs(1);

type ResponseStream<T> = Pin<Box<dyn Stream<Item = Result<T, RpcStatus>> + Send>>;

/// Binds `listen`, tells systemd the daemon is ready, and serves until `shutdown` resolves.
pub(crate) async fn serve(
    listen: SocketAddr,
    shared: Arc<Shared>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServiceError> {
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .map_err(|source| ServiceError::Listen {
            address: listen,
            source,
        })?;
    let local = listener.local_addr().unwrap_or(listen);
    tracing::info!("API listening on {local}");
    notify::ready(&format!("idle; API on {local}"));
    let (health, health_service) = tonic_health::server::health_reporter();
    // The first answer is set before the server accepts a call.
    let serving = is_serving(&shared);
    set_health(&health, serving).await;
    tokio::spawn(report_health(health, Arc::clone(&shared), serving));
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(super::proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection()
        .build_v1()
        .map_err(|e| ServiceError::Api(format!("the reflection service: {e}")))?;
    let reflection_v1alpha = reflection()
        .build_v1alpha()
        .map_err(|e| ServiceError::Api(format!("the reflection service: {e}")))?;
    let auth = Arc::clone(&shared);
    let service =
        CellServer::with_interceptor(Api { shared }, move |request| authenticate(&auth, request));
    // Health and reflection answer without the token: a probe or `grpcurl` needs none, and
    // they tell no more than the published .proto and whether the robot link is up.
    tonic::transport::Server::builder()
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(service)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), shutdown)
        .await
        .map_err(|e| ServiceError::Api(e.to_string()))
}

/// How often the health service's status follows the loop.
const HEALTH_PERIOD: Duration = Duration::from_millis(100);

/// `grpc.health.v1`: SERVING while the control loop cycles and the robot link is up, for the
/// whole server ("") and for `selfcal.v1.Cell`; NOT_SERVING while the link is lost or the loop
/// stalled (a campaign could not start), and once the daemon is stopping.
fn is_serving(shared: &Shared) -> bool {
    !shared.telemetry.link_lost()
        && !shared.loop_stalled.load(Ordering::Relaxed)
        && !shared.stopping.load(Ordering::Relaxed)
}

async fn set_health(reporter: &tonic_health::server::HealthReporter, serving: bool) {
    use tonic::server::NamedService;
    use tonic_health::ServingStatus;
    let status = if serving {
        ServingStatus::Serving
    } else {
        ServingStatus::NotServing
    };
    reporter.set_service_status("", status).await;
    reporter
        .set_service_status(<CellServer<Api> as NamedService>::NAME, status)
        .await;
}

/// Keeps the health service on [`is_serving`], looking every [`HEALTH_PERIOD`].
async fn report_health(
    reporter: tonic_health::server::HealthReporter,
    shared: Arc<Shared>,
    mut serving: bool,
) {
    loop {
        tokio::time::sleep(HEALTH_PERIOD).await;
        let now = is_serving(&shared);
        if now != serving {
            set_health(&reporter, now).await;
            serving = now;
        }
    }
}

/// Every call carries `authorization: Bearer <token>` when the daemon has a token.
fn authenticate(shared: &Shared, request: Request<()>) -> Result<Request<()>, RpcStatus> {
    let expected = match shared.token.read() {
        Ok(token) => token.clone(),
        Err(_) => return Err(RpcStatus::internal("the token store is unusable")),
    };
    let Some(expected) = expected else {
        return Ok(request);
    };
    let given = request
        .metadata()
        .get("authorization")
        .and_then(|value| value.to_str().ok())
        .and_then(bearer_token);
    match given {
        Some(token) if same_secret(token.as_bytes(), expected.as_bytes()) => Ok(request),
        Some(_) => Err(RpcStatus::unauthenticated(
            "the bearer token is not this daemon's",
        )),
        None => Err(RpcStatus::unauthenticated(
            "this daemon needs a bearer token: send the metadata `authorization: Bearer <token>` \
             (selfcal ctl --token-file FILE)",
        )),
    }
}

/// Compares in time independent of the contents and of the lengths: both are hashed to the
/// same length first (SHA-256), and the digests compared in constant time (`subtle`), so
/// timing tells nothing of the token, not even how long it is.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    use sha2::{Digest, Sha256};
    use subtle::ConstantTimeEq;
    Sha256::digest(a)
        .as_slice()
        .ct_eq(Sha256::digest(b).as_slice())
        .into()
}

/// The token of an `authorization` value: the scheme is matched without regard to case
/// (RFC 9110, 11.1), the spaces after it skipped.
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim_start_matches(' '))
}

/// The plan of a StartCampaign request, checked whole: `None` when it has none.
fn pushed_plan(
    poses: &[PlanPose],
    record_hold_s: Option<f64>,
    poses_per_sphere: usize,
    calibrate: bool,
) -> Result<Option<SweepPlan>, RpcStatus> {
    if poses.is_empty() {
        return match record_hold_s {
            Some(_) => Err(RpcStatus::invalid_argument(
                "record_hold_s without a plan: it sets a plan's recording length (the grid's is the daemon's process.record_hold_s)",
            )),
            None => Ok(None),
        };
    }
    if poses_per_sphere > 0 {
        return Err(RpcStatus::invalid_argument(
            "a plan and poses_per_sphere: give one (poses_per_sphere 0 with a plan)",
        ));
    }
    let plan = SweepPlan::from_poses(
        "the plan pushed over the API",
        poses.iter().map(|pose| plan_file::PlanPose {
            sphere: pose.sphere as usize,
            rotation: [pose.rotation_x, pose.rotation_y, pose.rotation_z],
            arm_angle: pose.arm_angle,
        }),
    )
    .and_then(|plan| plan.with_record_hold_s(record_hold_s))
    .map_err(|e| RpcStatus::invalid_argument(e.to_string()))?;
    if calibrate {
        crate::run::check_plan_calibratable(&plan).map_err(|e| {
            RpcStatus::invalid_argument(format!(
                "{e} (or set service.calibrate = false to record only)"
            ))
        })?;
    }
    Ok(Some(plan))
}

/// A tracker StartCampaign request's start, checked whole: its pushed plan (`None`: the
/// paper's, or a resumed campaign's own); the sphere campaign's fields are refused with it.
fn tracker_start(request: &StartCampaignRequest) -> Result<TrackerStart, RpcStatus> {
    if request.poses_per_sphere > 0 || !request.plan.is_empty() || request.record_hold_s.is_some() {
        return Err(RpcStatus::invalid_argument(
            "a tracker campaign takes no poses_per_sphere, plan or record_hold_s (those are the sphere campaign's): give its configurations in tracker_plan",
        ));
    }
    if request.tracker_plan.is_empty() {
        return Ok(TrackerStart { plan: None });
    }
    let groups: Vec<PlanGroup> = request
        .tracker_plan
        .iter()
        .map(|group| PlanGroup {
            arc_joint: (group.arc_joint > 0).then_some(group.arc_joint as usize),
            configurations_rad: group.configurations.iter().map(|c| c.q.clone()).collect(),
        })
        .collect();
    let plan = plan_from_groups(&groups)
        .map_err(|e| RpcStatus::invalid_argument(format!("the tracker plan: {e}")))?;
    Ok(TrackerStart { plan: Some(plan) })
}

struct Api {
    shared: Arc<Shared>,
}

#[tonic::async_trait]
impl Cell for Api {
    async fn start_campaign(
        &self,
        request: Request<StartCampaignRequest>,
    ) -> Result<Response<StartCampaignReply>, RpcStatus> {
        let request = request.into_inner();
        let config = self.shared.running_config();
        let tracker = match CampaignKind::try_from(request.kind) {
            Ok(CampaignKind::Tracker) => Some(tracker_start(&request)?),
            Ok(CampaignKind::Spheres | CampaignKind::Unspecified) => {
                if !request.tracker_plan.is_empty() {
                    return Err(RpcStatus::invalid_argument(
                        "a tracker_plan with a sphere campaign: set kind TRACKER",
                    ));
                }
                None
            }
            Err(_) => {
                return Err(RpcStatus::invalid_argument(format!(
                    "kind {} is not a campaign kind: SPHERES (1) or TRACKER (2)",
                    request.kind
                )));
            }
        };
        if tracker.is_some() && config.tracker == TrackerConfig::None {
            return Err(RpcStatus::failed_precondition(
                StartError::NoTracker.to_string(),
            ));
        }
        let grid = config.process.sweep.len();
        let asked = request.poses_per_sphere as usize;
        if asked > grid {
            return Err(RpcStatus::invalid_argument(format!(
                "poses_per_sphere {asked} is more than the sweep's {grid} poses a sphere (0: all of them)"
            )));
        }
        let minimum = crate::run::MIN_POSES_TO_CALIBRATE;
        if config.service.calibrate && asked > 0 && asked < minimum {
            return Err(RpcStatus::invalid_argument(format!(
                "poses_per_sphere {asked} cannot be calibrated: the fit needs at least {minimum} a sphere; \
                 ask for more, or set service.calibrate = false to record only"
            )));
        }
        let plan = pushed_plan(
            &request.plan,
            request.record_hold_s,
            asked,
            config.service.calibrate,
        )?;
        // A campaign cannot start on a robot that is not there: it would fail its first motion.
        if self.shared.loop_stalled.load(Ordering::Relaxed) {
            return Err(RpcStatus::unavailable(
                "the control loop has stalled (a hung robot driver): restart the daemon",
            ));
        }
        if self.shared.telemetry.link_lost() {
            return Err(RpcStatus::unavailable(
                "the robot link is lost: no state has arrived for longer than the loop tolerates; start once the robot is back",
            ));
        }
        self.shared
            .claim()
            .map_err(|e| RpcStatus::failed_precondition(e.to_string()))?;
        let (reply, answer) = tokio::sync::oneshot::channel();
        let start = StartRequest {
            new_campaign: request.new_campaign,
            poses_per_sphere: (request.poses_per_sphere > 0)
                .then_some(request.poses_per_sphere as usize),
            plan,
            tracker,
            reply: Some(reply),
        };
        let sent = match self.shared.starts.lock() {
            Ok(starts) => starts.send(start).is_ok(),
            Err(_) => false,
        };
        if !sent {
            self.shared.release();
            return Err(RpcStatus::unavailable("the supervisor is gone"));
        }
        match answer.await {
            Ok(Ok(started)) => Ok(Response::new(StartCampaignReply {
                campaign: started.campaign,
                resumed: started.resumed,
                planned: started.planned as u32,
                refused: started
                    .unreachable
                    .into_iter()
                    .map(|(key, reason)| RefusedPose {
                        sphere: key.sphere as u32 + 1,
                        pose_index: key.index as u32,
                        reason,
                    })
                    .collect(),
                refused_points: started
                    .refused_points
                    .into_iter()
                    .map(|(key, reason)| RefusedPoint {
                        group: key.group as u32,
                        point: key.point as u32,
                        reason,
                    })
                    .collect(),
            })),
            Ok(Err(refused)) => Err(RpcStatus::failed_precondition(refused.to_string())),
            Err(_) => Err(RpcStatus::unavailable("the supervisor stopped")),
        }
    }

    async fn abort_campaign(
        &self,
        _request: Request<AbortCampaignRequest>,
    ) -> Result<Response<AbortCampaignReply>, RpcStatus> {
        Ok(Response::new(AbortCampaignReply {
            aborting: self.shared.request_abort(),
        }))
    }

    async fn get_status(
        &self,
        _request: Request<GetStatusRequest>,
    ) -> Result<Response<Status>, RpcStatus> {
        Ok(Response::new(self.shared.status_now()))
    }

    type WatchStatusStream = ResponseStream<Status>;

    async fn watch_status(
        &self,
        _request: Request<GetStatusRequest>,
    ) -> Result<Response<Self::WatchStatusStream>, RpcStatus> {
        let (sender, receiver) = mpsc::channel(16);
        let shared = Arc::clone(&self.shared);
        let mut changes = shared.status.subscribe();
        let mut closing = shared.closing.subscribe();
        tokio::spawn(async move {
            loop {
                changes.mark_unchanged();
                // The daemon closing: one last status (STOPPING), then the end of the stream.
                let last = *closing.borrow_and_update();
                if sender.send(Ok(shared.status_now())).await.is_err() || last {
                    return;
                }
                tokio::select! {
                    changed = changes.changed() => if changed.is_err() { return },
                    _ = tokio::time::sleep(WATCH_REFRESH) => {}
                    _ = sender.closed() => return,
                    _ = closing.changed() => continue,
                }
                tokio::time::sleep(WATCH_MIN_PERIOD).await;
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(receiver))))
    }

    type StreamPosesStream = ResponseStream<PoseRecord>;

    async fn stream_poses(
        &self,
        request: Request<StreamPosesRequest>,
    ) -> Result<Response<Self::StreamPosesStream>, RpcStatus> {
        let request = request.into_inner();
        let shared = Arc::clone(&self.shared);
        let (sender, receiver) = mpsc::channel(BATCH);
        // SQLite is synchronous: the opening runs off the runtime, and the follower is a thread
        // of its own, one per subscriber, at most MAX_POSE_STREAMS of them.
        if request.from_sequence > MAX_SEQUENCE {
            return Err(RpcStatus::invalid_argument(format!(
                "from_sequence {} is beyond any sequence number (at most {MAX_SEQUENCE}); 0 or 1 is the first pose",
                request.from_sequence
            )));
        }
        tokio::task::spawn_blocking(move || {
            let (name, folder) = shared
                .campaign_folder(&request.campaign)
                .map_err(|e| RpcStatus::not_found(e.to_string()))?;
            let store = Store::open_read_only(&folder.join(STORE_FILE))
                .map_err(|e| RpcStatus::internal(e.to_string()))?;
            if shared.pose_streams.fetch_add(1, Ordering::SeqCst) >= MAX_POSE_STREAMS {
                shared.pose_streams.fetch_sub(1, Ordering::SeqCst);
                return Err(RpcStatus::resource_exhausted(format!(
                    "{MAX_POSE_STREAMS} pose streams are open already"
                )));
            }
            let follower = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("selfcal-poses".into())
                .spawn(move || {
                    follow(
                        &store,
                        &follower,
                        &name,
                        request.from_sequence.max(1),
                        request.include_samples,
                        &sender,
                    );
                    follower.pose_streams.fetch_sub(1, Ordering::SeqCst);
                })
                .map(|_| ())
                .map_err(|e| {
                    shared.pose_streams.fetch_sub(1, Ordering::SeqCst);
                    RpcStatus::resource_exhausted(e.to_string())
                })
        })
        .await
        .map_err(|e| RpcStatus::internal(e.to_string()))??;
        Ok(Response::new(Box::pin(ReceiverStream::new(receiver))))
    }

    async fn get_calibration(
        &self,
        request: Request<GetCalibrationRequest>,
    ) -> Result<Response<Calibration>, RpcStatus> {
        let shared = Arc::clone(&self.shared);
        let campaign = request.into_inner().campaign;
        tokio::task::spawn_blocking(move || calibration(&shared, &campaign))
            .await
            .map_err(|e| RpcStatus::internal(e.to_string()))?
            .map(Response::new)
    }
}

/// The model file of a campaign, or why there is none.
fn calibration(shared: &Shared, campaign: &str) -> Result<Calibration, RpcStatus> {
    let (campaign, folder) = shared
        .campaign_folder(campaign)
        .map_err(|e| RpcStatus::not_found(e.to_string()))?;
    // A tracker campaign's model is its laser calibration.
    let model = if folder.join(LASER_MODEL_FILE).is_file() {
        LASER_MODEL_FILE
    } else {
        MODEL_FILE
    };
    match std::fs::read_to_string(folder.join(model)) {
        Ok(model_toml) => Ok(Calibration {
            campaign,
            model_toml,
        }),
        Err(_) if folder.join(REJECTED_MODEL_FILE).is_file() => Err(RpcStatus::not_found(format!(
            "the fit of campaign {campaign} was refused as implausible: see {}",
            folder.join(REJECTED_MODEL_FILE).display()
        ))),
        Err(_) => Err(RpcStatus::not_found(format!(
            "campaign {campaign} has no calibration: it is not complete, or calibration is off \
             (service.calibrate); `selfcal calibrate --store {}` fits it",
            folder.display()
        ))),
    }
}

/// Sends every finished pose from `next` on, then follows the store while the campaign runs.
fn follow(
    store: &Store,
    shared: &Shared,
    campaign: &str,
    mut next: u64,
    include_samples: bool,
    sender: &mpsc::Sender<Result<PoseRecord, RpcStatus>>,
) {
    let mut last_look = false;
    loop {
        let batch = match store.finished_since(next, BATCH) {
            Ok(batch) => batch,
            Err(e) => {
                deliver(sender, shared, Err(RpcStatus::internal(e.to_string())));
                return;
            }
        };
        for pose in &batch {
            let samples = if include_samples && pose.summary.is_some() {
                match store.samples(pose.row.planned.key) {
                    Ok(samples) => samples.unwrap_or_default(),
                    Err(e) => {
                        deliver(sender, shared, Err(RpcStatus::internal(e.to_string())));
                        return;
                    }
                }
            } else {
                Vec::new()
            };
            if !deliver(sender, shared, Ok(pose_record(campaign, pose, &samples))) {
                return;
            }
            next = pose.sequence + 1;
        }
        if batch.len() == BATCH {
            continue;
        }
        let live =
            shared.busy.load(Ordering::Acquire) && shared.status.borrow().campaign == campaign;
        if !live {
            // One more look after the campaign ended, for the poses it committed meanwhile.
            if last_look {
                return;
            }
            last_look = true;
            continue;
        }
        if sender.is_closed() || *shared.closing.borrow() {
            return;
        }
        std::thread::sleep(FOLLOW_PERIOD);
    }
}

/// Queues `item` for the subscriber, waiting while its queue is full; false when the
/// subscriber is gone or the daemon closes (a reader that stops reading cannot hold it up).
fn deliver(
    sender: &mpsc::Sender<Result<PoseRecord, RpcStatus>>,
    shared: &Shared,
    mut item: Result<PoseRecord, RpcStatus>,
) -> bool {
    loop {
        match sender.try_send(item) {
            Ok(()) => return true,
            Err(mpsc::error::TrySendError::Closed(_)) => return false,
            Err(mpsc::error::TrySendError::Full(back)) => {
                if *shared.closing.borrow() {
                    return false;
                }
                item = back;
                std::thread::sleep(FOLLOW_PERIOD / 5);
            }
        }
    }
}

fn pose_record(campaign: &str, pose: &FinishedPose, samples: &[Sample]) -> PoseRecord {
    let key = pose.row.planned.key;
    let (mean_q, std_q, mean_torque) = match &pose.summary {
        Some(summary) => (
            summary.mean_joints.to_vec(),
            summary.std_joints.to_vec(),
            summary.mean_torque.to_vec(),
        ),
        None => Default::default(),
    };
    PoseRecord {
        sequence: pose.sequence,
        campaign: campaign.to_owned(),
        sphere: key.sphere as u32 + 1,
        pose_index: key.index as u32,
        status: pose.row.status.as_str().to_owned(),
        attempts: pose.row.attempts,
        reason: pose.row.reason.clone().unwrap_or_default(),
        target_rotation: pose.row.planned.rotation.to_vec(),
        arm_angle: pose.row.planned.arm_angle,
        mean_q,
        std_q,
        mean_torque,
        samples: samples
            .iter()
            .map(|s| WireSample {
                time: s.time,
                q: s.joints.to_vec(),
                torque: s.torque.to_vec(),
                external_torque: s.external_torque.to_vec(),
                force: s.force.to_vec(),
                moment: s.moment.to_vec(),
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::{bearer_token, same_secret};

    #[test]
    fn the_bearer_scheme_is_matched_without_regard_to_case() {
        assert_eq!(bearer_token("Bearer abc"), Some("abc"));
        assert_eq!(bearer_token("bearer abc"), Some("abc"));
        assert_eq!(bearer_token("BEARER   abc"), Some("abc"));
        assert_eq!(bearer_token("Basic abc"), None);
        assert_eq!(bearer_token("Bearerabc"), None);
        assert_eq!(bearer_token("Bearer"), None);
    }

    #[test]
    fn secrets_compare_whole() {
        assert!(same_secret(b"s3cret", b"s3cret"));
        assert!(!same_secret(b"s3cret", b"s3creT"));
        assert!(!same_secret(b"s3cret", b"s3cre"));
        assert!(!same_secret(b"", b"x"));
    }
}
