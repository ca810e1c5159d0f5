//! One MCAP file per campaign, JSON-encoded messages with JSON schemas (what Foxglove plots
//! without a plugin), zstd-compressed chunks, log times on the robot's clock [ns].
//!
//! Channels:
//! - `/joint_states`: `q` [rad] of every recorded sample;
//! - `/torques`: measured and external joint torques [Nm];
//! - `/wrench`: the external force [N] and moment [Nm] at the TCP;
//! - `/pose_events`: one message per finished pose (sequence, sphere, status, target
//!   rotations, arm angle, mean and std of q), at the time of its last sample.
//!
//! Every sample message carries `sphere` and `pose_index`, so a plot can be filtered per pose.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use serde_json::json;

use super::{EmitError, ExportReport, for_each_finished};
use crate::store::{PoseStatus, Store};

/// The channels, in the order they are added.
pub const TOPICS: [&str; 4] = ["/joint_states", "/torques", "/wrench", "/pose_events"];

fn vector(description: &str, unit: &str, length: usize) -> serde_json::Value {
    json!({
        "type": "array",
        "items": { "type": "number" },
        "minItems": length,
        "maxItems": length,
        "description": format!("{description} [{unit}]"),
    })
}

fn sample_schema(name: &str, fields: serde_json::Value) -> serde_json::Value {
    let mut properties = json!({
        "time": { "type": "number", "description": "robot clock [s]" },
        "sphere": { "type": "integer", "description": "1-based" },
        "pose_index": { "type": "integer" },
    });
    if let (Some(properties), Some(fields)) = (properties.as_object_mut(), fields.as_object()) {
        properties.extend(fields.clone());
    }
    json!({ "title": name, "type": "object", "properties": properties })
}

/// The JSON schema of each topic, in [`TOPICS`] order.
fn schemas() -> [(&'static str, serde_json::Value); 4] {
    [
        (
            "selfcal.JointState",
            sample_schema(
                "selfcal.JointState",
                json!({ "q": vector("joint positions q1..q7", "rad", 7) }),
            ),
        ),
        (
            "selfcal.JointTorques",
            sample_schema(
                "selfcal.JointTorques",
                json!({
                    "tau": vector("measured joint torques", "Nm", 7),
                    "tau_ext": vector("external joint torques", "Nm", 7),
                }),
            ),
        ),
        (
            "selfcal.Wrench",
            sample_schema(
                "selfcal.Wrench",
                json!({
                    "force": vector("external force at the TCP, base frame", "N", 3),
                    "moment": vector("external moment at the TCP, base frame", "Nm", 3),
                }),
            ),
        ),
        (
            "selfcal.PoseEvent",
            json!({
                "title": "selfcal.PoseEvent",
                "type": "object",
                "properties": {
                    "campaign": { "type": "string" },
                    "sequence": { "type": "integer" },
                    "sphere": { "type": "integer", "description": "1-based" },
                    "pose_index": { "type": "integer" },
                    "status": { "type": "string", "enum": [PoseStatus::Recorded.as_str(), PoseStatus::Skipped.as_str()] },
                    "attempts": { "type": "integer" },
                    "reason": { "type": "string" },
                    "target_rotation": vector("rotations about the base x, y, z", "rad", 3),
                    "arm_angle": { "type": "number", "description": "[rad]" },
                    "mean_q": vector("mean joint positions", "rad", 7),
                    "std_q": vector("standard deviation of the joint positions", "rad", 7),
                },
            }),
        ),
    ]
}

fn nanoseconds(time_s: f64) -> u64 {
    (time_s.max(0.0) * 1e9).round() as u64
}

/// Writes the campaign in `store` to the MCAP file `path`.
pub fn write_mcap(store: &Store, campaign: &str, path: &Path) -> Result<ExportReport, EmitError> {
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
    let mut channels = [0u16; 4];
    for ((topic, (name, schema)), channel) in TOPICS.iter().zip(schemas()).zip(&mut channels) {
        let schema = writer
            .add_schema(name, "jsonschema", schema.to_string().as_bytes())
            .map_err(failed)?;
        let metadata = BTreeMap::from([("campaign".to_owned(), campaign.to_owned())]);
        *channel = writer
            .add_channel(schema, topic, "json", &metadata)
            .map_err(failed)?;
    }
    let mut sequences = [0u32; 4];
    let mut report = ExportReport {
        files: vec![path.to_owned()],
        ..ExportReport::default()
    };
    let mut last_time = 0.0_f64;
    let mut write = |channel: usize, time: f64, message: serde_json::Value| {
        sequences[channel] += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channels[channel],
            sequence: sequences[channel],
            log_time: nanoseconds(time),
            publish_time: nanoseconds(time),
        };
        writer
            .write_to_known_channel(&header, message.to_string().as_bytes())
            .map_err(failed)
    };
    for_each_finished(store, |pose| {
        let key = pose.row.planned.key;
        let (sphere, index) = (key.sphere + 1, key.index);
        if pose.summary.is_some() {
            for sample in store.samples(key)?.unwrap_or_default() {
                let time = sample.time;
                last_time = last_time.max(time);
                write(
                    0,
                    time,
                    json!({ "time": time, "sphere": sphere, "pose_index": index, "q": sample.joints }),
                )?;
                write(
                    1,
                    time,
                    json!({ "time": time, "sphere": sphere, "pose_index": index,
                            "tau": sample.torque, "tau_ext": sample.external_torque }),
                )?;
                write(
                    2,
                    time,
                    json!({ "time": time, "sphere": sphere, "pose_index": index,
                            "force": sample.force, "moment": sample.moment }),
                )?;
                report.samples += 1;
            }
        }
        let mut event = json!({
            "campaign": campaign,
            "sequence": pose.sequence,
            "sphere": sphere,
            "pose_index": index,
            "status": pose.row.status.as_str(),
            "attempts": pose.row.attempts,
            "reason": pose.row.reason.clone().unwrap_or_default(),
            "target_rotation": pose.row.planned.rotation,
            "arm_angle": pose.row.planned.arm_angle,
        });
        if let (Some(summary), Some(fields)) = (&pose.summary, event.as_object_mut()) {
            fields.insert("mean_q".into(), json!(summary.mean_joints));
            fields.insert("std_q".into(), json!(summary.std_joints));
        }
        write(3, last_time, event)?;
        report.poses += 1;
        Ok(())
    })?;
    writer.finish().map_err(failed)?;
    Ok(report)
}
