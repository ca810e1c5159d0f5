//! Two CSV files: one row per finished pose (`poses.csv`) and one per raw sample of the
//! recorded poses (`samples.csv`). Angles in radians, torques in Nm, forces in N, time in
//! seconds of the robot's clock; spheres 1-based, as everywhere a person reads them.

use std::path::Path;

use super::{EmitError, ExportProgress, ExportReport, for_each_finished};
use crate::store::Store;

/// The columns of `poses.csv`, in order.
pub const POSE_COLUMNS: &[&str] = &[
    "campaign",
    "sequence",
    "sphere",
    "pose_index",
    "rx_rad",
    "ry_rad",
    "rz_rad",
    "arm_angle_rad",
    "mean_q1_rad",
    "mean_q2_rad",
    "mean_q3_rad",
    "mean_q4_rad",
    "mean_q5_rad",
    "mean_q6_rad",
    "mean_q7_rad",
    "std_q1_rad",
    "std_q2_rad",
    "std_q3_rad",
    "std_q4_rad",
    "std_q5_rad",
    "std_q6_rad",
    "std_q7_rad",
    "status",
    "attempts",
    "reason",
];

/// The columns of `samples.csv`, in order.
pub const SAMPLE_COLUMNS: &[&str] = &[
    "campaign",
    "sequence",
    "sphere",
    "pose_index",
    "time_s",
    "q1_rad",
    "q2_rad",
    "q3_rad",
    "q4_rad",
    "q5_rad",
    "q6_rad",
    "q7_rad",
    "tau1_nm",
    "tau2_nm",
    "tau3_nm",
    "tau4_nm",
    "tau5_nm",
    "tau6_nm",
    "tau7_nm",
    "tau_ext1_nm",
    "tau_ext2_nm",
    "tau_ext3_nm",
    "tau_ext4_nm",
    "tau_ext5_nm",
    "tau_ext6_nm",
    "tau_ext7_nm",
    "fx_n",
    "fy_n",
    "fz_n",
    "mx_nm",
    "my_nm",
    "mz_nm",
];

/// Writes `poses.csv` and `samples.csv` of `store` into `folder` (created).
/// Unrecorded poses have empty statistics cells; `reason` is empty unless the pose was skipped.
pub fn write_csv(
    store: &Store,
    campaign: &str,
    folder: &Path,
    progress: &mut dyn ExportProgress,
) -> Result<ExportReport, EmitError> {
    crate::files::create_dir_all(folder).map_err(|source| EmitError::Write {
        path: folder.to_owned(),
        source,
    })?;
    let poses_path = folder.join("poses.csv");
    let samples_path = folder.join("samples.csv");
    let open = |path: &Path| {
        crate::files::create(path)
            .map(csv::Writer::from_writer)
            .map_err(|source| EmitError::Write {
                path: path.to_owned(),
                source,
            })
    };
    let mut poses = open(&poses_path)?;
    let mut samples = open(&samples_path)?;
    let failed = |path: &Path| {
        let path = path.to_owned();
        move |e: csv::Error| EmitError::Format {
            path: path.clone(),
            message: e.to_string(),
        }
    };
    poses
        .write_record(POSE_COLUMNS)
        .map_err(failed(&poses_path))?;
    samples
        .write_record(SAMPLE_COLUMNS)
        .map_err(failed(&samples_path))?;
    let mut report = ExportReport {
        files: vec![poses_path.clone(), samples_path.clone()],
        ..ExportReport::default()
    };
    let mut record: Vec<String> = Vec::with_capacity(SAMPLE_COLUMNS.len());
    for_each_finished(store, progress, |pose| {
        let key = pose.row.planned.key;
        let head = [
            campaign.to_owned(),
            pose.sequence.to_string(),
            (key.sphere + 1).to_string(),
            key.index.to_string(),
        ];
        record.clear();
        record.extend(head.iter().cloned());
        record.extend(pose.row.planned.rotation.iter().map(|r| r.to_string()));
        record.push(pose.row.planned.arm_angle.to_string());
        match &pose.summary {
            Some(summary) => {
                record.extend(summary.mean_joints.iter().map(|q| q.to_string()));
                record.extend(summary.std_joints.iter().map(|q| q.to_string()));
            }
            None => record.extend(std::iter::repeat_n(String::new(), 14)),
        }
        record.push(pose.row.status.as_str().to_owned());
        record.push(pose.row.attempts.to_string());
        record.push(pose.row.reason.clone().unwrap_or_default());
        poses.write_record(&record).map_err(failed(&poses_path))?;
        report.poses += 1;
        if pose.summary.is_none() {
            return Ok(());
        }
        for sample in store.samples(key)?.unwrap_or_default() {
            record.clear();
            record.extend(head.iter().cloned());
            record.push(sample.time.to_string());
            for values in [
                &sample.joints[..],
                &sample.torque[..],
                &sample.external_torque[..],
                &sample.force[..],
                &sample.moment[..],
            ] {
                record.extend(values.iter().map(|v| v.to_string()));
            }
            samples
                .write_record(&record)
                .map_err(failed(&samples_path))?;
            report.samples += 1;
        }
        Ok(())
    })?;
    for (writer, path) in [(&mut poses, &poses_path), (&mut samples, &samples_path)] {
        writer.flush().map_err(|source| EmitError::Write {
            path: path.clone(),
            source,
        })?;
    }
    Ok(report)
}
