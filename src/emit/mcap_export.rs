//! One MCAP file per campaign: protobuf messages (`proto/export.proto`) whose schema, the
//! encoded file descriptors, travels in the file, so Foxglove and any MCAP reader decode them
//! with no plugin; zstd-compressed chunks; a metadata record of the campaign.
//!
//! Channels:
//! - `/samples` (`selfcal.export.v1.Sample`): every raw sample of the recorded poses, joints,
//!   torques and the wrench in one message per control cycle: one message header instead of
//!   three, and the time and pose once;
//! - `/pose_events` (`selfcal.export.v1.PoseEvent`): one message per finished pose.
//!
//! Log times are the wall clock, the campaign's start (the store's `created`) plus the robot
//! clock, so a viewer's timeline shows the day the campaign ran; each message carries the robot
//! clock itself (`robot_time`). A store without a start time logs on the robot clock from 0.
//!
//! The metadata record `selfcal` holds the campaign's name, start, seed, scenario, poses per
//! sphere, the selfcal version that exported it, and the configuration the campaign ran with.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use prost::Message;

use super::{EmitError, ExportProgress, ExportReport, for_each_finished};
use crate::store::Store;

/// The messages of `proto/export.proto`.
#[allow(clippy::all, missing_docs)]
pub mod messages {
    tonic::include_proto!("selfcal.export.v1");
}

/// The encoded file descriptors of `proto/export.proto`: each channel's schema data.
const SCHEMA: &[u8] = tonic::include_file_descriptor_set!("export_descriptor");

/// The channels: topic and message type.
pub const TOPICS: [(&str, &str); 2] = [
    ("/samples", "selfcal.export.v1.Sample"),
    ("/pose_events", "selfcal.export.v1.PoseEvent"),
];

/// The metadata record's name.
pub const METADATA_NAME: &str = "selfcal";

fn nanoseconds(time_s: f64) -> u64 {
    (time_s.max(0.0) * 1e9).round() as u64
}

/// The campaign's start [ns since 1970], when the store says it.
fn start_ns(store: &Store) -> Result<Option<u64>, EmitError> {
    let created = store.campaign_created()?;
    Ok(created
        .as_deref()
        .and_then(crate::text::parse_utc_timestamp)
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as u64))
}

fn metadata(store: &Store, campaign: &str) -> Result<BTreeMap<String, String>, EmitError> {
    let mut fields = BTreeMap::from([
        ("campaign".to_owned(), campaign.to_owned()),
        (
            "exported_by".to_owned(),
            concat!("selfcal ", env!("CARGO_PKG_VERSION")).to_owned(),
        ),
        (
            "frames".to_owned(),
            "q: joint order q1..q7; wrench: at the TCP, world frame".to_owned(),
        ),
    ]);
    let mut put = |key: &str, value: Option<String>| {
        if let Some(value) = value {
            fields.insert(key.to_owned(), value);
        }
    };
    put("created", store.campaign_created()?);
    put("seed", store.campaign_seed()?.map(|s| s.to_string()));
    put("scenario", store.campaign_scenario()?);
    put(
        "poses_per_sphere",
        Some(
            store
                .campaign_poses_per_sphere()?
                .map_or_else(|| "all".to_owned(), |n| n.to_string()),
        ),
    );
    put("config", store.campaign_config()?);
    Ok(fields)
}

fn floats(values: &[f64]) -> Vec<f32> {
    values.iter().map(|&v| v as f32).collect()
}

/// Writes the campaign in `store` to the MCAP file `path`.
pub fn write_mcap(
    store: &Store,
    campaign: &str,
    path: &Path,
    progress: &mut dyn ExportProgress,
) -> Result<ExportReport, EmitError> {
    let failed = |e: mcap::McapError| EmitError::Format {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let file = crate::files::create(path).map_err(|source| EmitError::Write {
        path: path.to_owned(),
        source,
    })?;
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("")
        .library(concat!("selfcal ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(failed)?;
    writer
        .write_metadata(&mcap::records::Metadata {
            name: METADATA_NAME.to_owned(),
            metadata: metadata(store, campaign)?,
        })
        .map_err(failed)?;
    let mut channels = [0u16; 2];
    for ((topic, name), channel) in TOPICS.iter().zip(&mut channels) {
        let schema = writer
            .add_schema(name, "protobuf", SCHEMA)
            .map_err(failed)?;
        let metadata = BTreeMap::from([("campaign".to_owned(), campaign.to_owned())]);
        *channel = writer
            .add_channel(schema, topic, "protobuf", &metadata)
            .map_err(failed)?;
    }
    let start = start_ns(store)?.unwrap_or(0);
    let mut sequences = [0u32; 2];
    let mut report = ExportReport {
        files: vec![path.to_owned()],
        ..ExportReport::default()
    };
    let mut buffer = Vec::with_capacity(512);
    let mut last_time = 0.0_f64;
    let mut write = |channel: usize, time: f64, message: &[u8]| {
        sequences[channel] += 1;
        let log_time = start.saturating_add(nanoseconds(time));
        let header = mcap::records::MessageHeader {
            channel_id: channels[channel],
            sequence: sequences[channel],
            log_time,
            publish_time: log_time,
        };
        writer
            .write_to_known_channel(&header, message)
            .map_err(failed)
    };
    for_each_finished(store, progress, |pose| {
        let key = pose.row.planned.key;
        let (sphere, pose_index) = (key.sphere as u32 + 1, key.index as u32);
        if pose.summary.is_some() {
            for sample in store.samples(key)?.unwrap_or_default() {
                last_time = last_time.max(sample.time);
                let message = messages::Sample {
                    robot_time: sample.time,
                    sphere,
                    pose_index,
                    q: sample.joints.to_vec(),
                    tau: floats(&sample.torque),
                    tau_ext: floats(&sample.external_torque),
                    force: floats(&sample.force),
                    moment: floats(&sample.moment),
                };
                buffer.clear();
                message.encode_raw(&mut buffer);
                write(0, sample.time, &buffer)?;
                report.samples += 1;
            }
        }
        let summary = pose.summary.as_ref();
        let event = messages::PoseEvent {
            campaign: campaign.to_owned(),
            sequence: pose.sequence,
            sphere,
            pose_index,
            status: pose.row.status.as_str().to_owned(),
            attempts: pose.row.attempts,
            reason: pose.row.reason.clone().unwrap_or_default(),
            target_rotation: pose.row.planned.rotation.to_vec(),
            arm_angle: pose.row.planned.arm_angle,
            mean_q: summary.map(|s| s.mean_joints.to_vec()).unwrap_or_default(),
            std_q: summary.map(|s| s.std_joints.to_vec()).unwrap_or_default(),
            robot_time: last_time,
        };
        buffer.clear();
        event.encode_raw(&mut buffer);
        write(1, last_time, &buffer)?;
        report.poses += 1;
        Ok(())
    })?;
    writer.finish().map_err(failed)?;
    Ok(report)
}
