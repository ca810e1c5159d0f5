//! Daemon mode (`selfcal run`): the backend and control loop for the daemon's life, campaigns
//! on request over the cell's gRPC API, signals, systemd (notify, watchdog), real-time set-up;
//! and the API's client (`selfcal ctl`).
//!
//! The daemon is one process per cell. Everything it records goes through the campaign's store
//! first; the API only ever reads what the store committed, so nothing a subscriber sees can
//! be lost in a crash, and nothing lost in a disconnect cannot be fetched again.

mod api;
pub mod client;
pub mod daemon;
pub mod notify;
pub mod realtime;
mod shared;
mod signals;

/// The generated protobuf types and gRPC stubs of `proto/selfcal.proto`.
#[allow(clippy::all, missing_docs)]
pub mod proto {
    tonic::include_proto!("selfcal.v1");

    /// The encoded descriptors of `proto/selfcal.proto`, for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        tonic::include_file_descriptor_set!("selfcal_descriptor");
}

pub use daemon::run;
pub use shared::{CAMPAIGN_PREFIX, ServiceError, latest_campaign};
