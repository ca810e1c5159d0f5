//! The tracker over the network (`proto/tracker.proto`, docs/TRACKER.md): [`GrpcTracker`] is
//! the client the tracker campaign measures through, [`serve`] puts any [`Tracker`] behind the
//! service (a bridge written in Rust, the dry-run's `--tracker-over-grpc`, the tests).
//!
//! The campaign runs on a plain thread, so the client owns a one-thread tokio runtime and
//! blocks on each call, bounded by its timeout. A reply is checked before it becomes a
//! reading: a position that is not finite or not of this world, an echo of another request, a
//! result the bridge left unset, are refusals with the reason, never numbers.

use std::net::SocketAddr;
use std::sync::Mutex;
use std::time::Duration;

use nalgebra::Vector3;
use tokio::net::TcpListener;
use tonic::transport::Channel;

use super::{Tracker, TrackerError, TrackerReading};

pub mod proto {
    tonic::include_proto!("selfcal.tracker.v1");
}

use proto::tracker_client::TrackerClient;
use proto::{DescribeReply, DescribeRequest, MeasureReply, MeasureRequest, MeasureResult};

/// The largest coordinate a reading may have [mm]: beyond 100 m it is not this cell's.
const LARGEST_COORDINATE_MM: f64 = 1e5;

/// How long a measurement may take by default: a tracker's stable reading takes a second or
/// two, a search for a lost target longer [s].
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);

/// A tracker behind the gRPC service.
pub struct GrpcTracker {
    runtime: tokio::runtime::Runtime,
    client: TrackerClient<Channel>,
    address: String,
    timeout: Duration,
    sequence: u64,
    /// What the bridge said it is.
    pub device: String,
}

impl GrpcTracker {
    /// Connects to the bridge at `address` (`http://host:port` or `host:port`) and asks it
    /// whether it is ready; a bridge that is not, or not there, is [`TrackerError::Unreachable`].
    pub fn connect(address: &str, timeout: Duration) -> Result<Self, TrackerError> {
        let unreachable =
            |message: String| TrackerError::Unreachable(format!("{address}: {message}"));
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| unreachable(format!("cannot start the client's runtime: {e}")))?;
        let uri = if address.contains("://") {
            address.to_owned()
        } else {
            format!("http://{address}")
        };
        let endpoint = Channel::from_shared(uri)
            .map_err(|e| unreachable(format!("not an address: {e}")))?
            .connect_timeout(timeout)
            .timeout(timeout);
        let channel = runtime
            .block_on(endpoint.connect())
            .map_err(|e| unreachable(e.to_string()))?;
        let mut client = TrackerClient::new(channel);
        let DescribeReply {
            device,
            ready,
            message,
        } = runtime
            .block_on(client.describe(DescribeRequest {}))
            .map_err(|status| unreachable(status.message().to_owned()))?
            .into_inner();
        if !ready {
            return Err(unreachable(format!("{device} is not ready: {message}")));
        }
        Ok(Self {
            runtime,
            client,
            address: address.to_owned(),
            timeout,
            sequence: 0,
            device,
        })
    }
}

impl Tracker for GrpcTracker {
    fn measure(&mut self, robot_time_s: f64) -> Result<TrackerReading, TrackerError> {
        self.sequence += 1;
        let request = MeasureRequest {
            sequence: self.sequence,
            robot_time_s,
            timeout_s: self.timeout.as_secs_f64(),
        };
        let reply = self
            .runtime
            .block_on(self.client.measure(request))
            .map_err(|status| {
                TrackerError::Unreachable(format!(
                    "{}: {} ({:?})",
                    self.address,
                    status.message(),
                    status.code()
                ))
            })?
            .into_inner();
        reading_of(&reply, self.sequence)
    }
}

/// The reading a reply holds, checked.
pub fn reading_of(reply: &MeasureReply, sequence: u64) -> Result<TrackerReading, TrackerError> {
    if reply.sequence != sequence {
        return Err(TrackerError::Refused(format!(
            "the bridge answered request {} to request {sequence}",
            reply.sequence
        )));
    }
    match MeasureResult::try_from(reply.result) {
        Ok(MeasureResult::Measured) => {
            let position_mm = Vector3::new(reply.x_mm, reply.y_mm, reply.z_mm);
            let plausible = |v: f64| v.is_finite() && v.abs() <= LARGEST_COORDINATE_MM;
            if !position_mm.iter().all(|&v| plausible(v)) {
                return Err(TrackerError::Refused(format!(
                    "the bridge's reading ({}, {}, {}) mm is not a position in this cell",
                    reply.x_mm, reply.y_mm, reply.z_mm
                )));
            }
            if !(reply.sigma_mm.is_finite() && reply.sigma_mm >= 0.0) {
                return Err(TrackerError::Refused(format!(
                    "the bridge's sigma {} mm is not a standard deviation",
                    reply.sigma_mm
                )));
            }
            Ok(TrackerReading {
                position_mm,
                time_s: reply.tracker_time_s,
                sigma_mm: reply.sigma_mm,
            })
        }
        Ok(MeasureResult::Refused) => Err(TrackerError::Refused(if reply.message.is_empty() {
            "no reason given".to_owned()
        } else {
            crate::text::excerpt(&reply.message).to_string()
        })),
        Ok(MeasureResult::OutOfRange) => Err(TrackerError::OutOfRange {
            distance_m: reply.distance_m,
            min_m: reply.min_range_m,
            max_m: reply.max_range_m,
        }),
        Ok(MeasureResult::Unspecified) | Err(_) => Err(TrackerError::Refused(format!(
            "the bridge answered result {}, which is none of MEASURED, REFUSED, OUT_OF_RANGE",
            reply.result
        ))),
    }
}

/// The reply a bridge gives for `measured`.
pub fn reply_of(measured: Result<TrackerReading, TrackerError>, sequence: u64) -> MeasureReply {
    match measured {
        Ok(reading) => MeasureReply {
            result: MeasureResult::Measured.into(),
            x_mm: reading.position_mm.x,
            y_mm: reading.position_mm.y,
            z_mm: reading.position_mm.z,
            sigma_mm: reading.sigma_mm,
            tracker_time_s: reading.time_s,
            sequence,
            ..MeasureReply::default()
        },
        Err(TrackerError::OutOfRange {
            distance_m,
            min_m,
            max_m,
        }) => MeasureReply {
            result: MeasureResult::OutOfRange.into(),
            distance_m,
            min_range_m: min_m,
            max_range_m: max_m,
            sequence,
            ..MeasureReply::default()
        },
        Err(error) => MeasureReply {
            result: MeasureResult::Refused.into(),
            message: error.to_string(),
            sequence,
            ..MeasureReply::default()
        },
    }
}

/// The service around a tracker.
struct Service<T> {
    tracker: Mutex<T>,
    device: String,
}

#[tonic::async_trait]
impl<T: Tracker + Send + 'static> proto::tracker_server::Tracker for Service<T> {
    async fn measure(
        &self,
        request: tonic::Request<MeasureRequest>,
    ) -> Result<tonic::Response<MeasureReply>, tonic::Status> {
        let request = request.into_inner();
        let sequence = request.sequence;
        let measured = match self.tracker.lock() {
            Ok(mut tracker) => tracker.measure(request.robot_time_s),
            Err(_) => Err(TrackerError::Unreachable("the tracker panicked".into())),
        };
        Ok(tonic::Response::new(reply_of(measured, sequence)))
    }

    async fn describe(
        &self,
        _: tonic::Request<DescribeRequest>,
    ) -> Result<tonic::Response<DescribeReply>, tonic::Status> {
        Ok(tonic::Response::new(DescribeReply {
            device: self.device.clone(),
            ready: true,
            message: String::new(),
        }))
    }
}

/// A tracker served on its own thread. Dropping it stops the service: no new connection is
/// accepted, and the thread ends once the open ones have closed (it is not waited for: a
/// client may keep its connection as long as it lives).
pub struct Served {
    pub address: SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Drop for Served {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// Serves `tracker` as `device` on `address` (port 0: any free one) from a thread of its own,
/// until the returned handle is dropped.
pub fn serve<T: Tracker + Send + 'static>(
    tracker: T,
    device: &str,
    address: SocketAddr,
) -> std::io::Result<Served> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let listener = runtime.block_on(TcpListener::bind(address))?;
    let address = listener.local_addr()?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let service = proto::tracker_server::TrackerServer::new(Service {
        tracker: Mutex::new(tracker),
        device: device.to_owned(),
    });
    std::thread::Builder::new()
        .name("tracker-service".into())
        .spawn(move || {
            let served = tonic::transport::Server::builder()
                .add_service(service)
                .serve_with_incoming_shutdown(
                    tokio_stream::wrappers::TcpListenerStream::new(listener),
                    async {
                        let _ = stopped.await;
                    },
                );
            if let Err(error) = runtime.block_on(served) {
                tracing::error!("the tracker service stopped: {error}");
            }
        })?;
    Ok(Served {
        address,
        stop: Some(stop),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tracker that answers from a list, and tells the robot times it was asked at.
    struct Scripted(
        Vec<Result<TrackerReading, TrackerError>>,
        std::sync::mpsc::Sender<f64>,
    );

    impl Tracker for Scripted {
        fn measure(&mut self, robot_time_s: f64) -> Result<TrackerReading, TrackerError> {
            let _ = self.1.send(robot_time_s);
            if self.0.is_empty() {
                return Err(TrackerError::Refused("no more answers".into()));
            }
            self.0.remove(0)
        }
    }

    #[test]
    fn readings_refusals_and_ranges_cross_the_network_as_they_were() {
        let reading = TrackerReading {
            position_mm: Vector3::new(512.25, -40.5, 733.125),
            time_s: 12.5,
            sigma_mm: 0.0245,
        };
        let answers = vec![
            Ok(reading),
            Err(TrackerError::Refused("beam broken".into())),
            Err(TrackerError::OutOfRange {
                distance_m: 41.0,
                min_m: 0.2,
                max_m: 35.0,
            }),
        ];
        let (asked_at, robot_times) = std::sync::mpsc::channel();
        let served = serve(
            Scripted(answers.clone(), asked_at),
            "scripted",
            "127.0.0.1:0".parse().unwrap(),
        )
        .unwrap();
        let mut client =
            GrpcTracker::connect(&served.address.to_string(), Duration::from_secs(5)).unwrap();
        assert_eq!(client.device, "scripted");
        assert_eq!(client.measure(17.25), answers[0]);
        let refused = client.measure(18.5).unwrap_err().to_string();
        assert!(refused.contains("beam broken"), "{refused}");
        assert_eq!(client.measure(19.75), answers[2].clone());
        // Out of answers: the scripted tracker refuses, and so does the reply.
        let refused = client.measure(21.0).unwrap_err();
        assert!(matches!(refused, TrackerError::Refused(_)), "{refused}");
        // The bridge was told the robot's clock at each request.
        let told: Vec<f64> = robot_times.try_iter().collect();
        assert_eq!(told, [17.25, 18.5, 19.75, 21.0]);
    }

    #[test]
    fn a_bridge_that_is_not_there_is_unreachable_at_connect() {
        // A port nothing listens on: bound and dropped.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let error = GrpcTracker::connect(&format!("127.0.0.1:{port}"), Duration::from_secs(2))
            .err()
            .unwrap();
        assert!(matches!(error, TrackerError::Unreachable(_)), "{error}");
        assert!(
            error.to_string().contains("check it and its bridge"),
            "{error}"
        );
    }

    #[test]
    fn replies_that_are_not_readings_are_refused_with_the_reason() {
        let good = reply_of(
            Ok(TrackerReading {
                position_mm: Vector3::new(1.0, 2.0, 3.0),
                time_s: 0.0,
                sigma_mm: 0.02,
            }),
            7,
        );
        assert!(reading_of(&good, 7).is_ok());
        let error = reading_of(&good, 8).unwrap_err().to_string();
        assert!(error.contains("answered request 7 to request 8"), "{error}");
        for (x, sigma, what) in [
            (f64::NAN, 0.02, "not a position"),
            (2e5, 0.02, "not a position"),
            (1.0, -1.0, "not a standard deviation"),
        ] {
            let reply = MeasureReply {
                x_mm: x,
                sigma_mm: sigma,
                ..good.clone()
            };
            let error = reading_of(&reply, 7).unwrap_err().to_string();
            assert!(error.contains(what), "{error}");
        }
        let unset = MeasureReply {
            result: 0,
            ..good.clone()
        };
        let error = reading_of(&unset, 7).unwrap_err().to_string();
        assert!(error.contains("result 0"), "{error}");
        let unknown = MeasureReply { result: 9, ..good };
        assert!(reading_of(&unknown, 7).is_err());
    }
}
