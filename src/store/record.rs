//! The on-disk form of a recorded sample, versioned apart from the control loop's
//! [`Sample`]: changing a loop struct must not silently change what a store holds, and a store
//! written by another build must be read as it was written or refused saying why.
//!
//! The version is the store's `PRAGMA user_version`, one for all its blobs. Version 1 is a
//! postcard sequence of [`SampleV1`]; a store from before the version was written
//! (`user_version` 0) holds the same bytes, so it reads as version 1. Version 2 adds a CRC-32
//! of those bytes after them, so a damaged blob is found by its checksum rather than decoded
//! into wrong numbers. A store keeps the version it was created with (an old store goes on
//! writing version 1); one of a newer version than this build knows is refused, never misread.

use crate::control::Sample;

/// The sample format this build writes into the stores it creates.
pub const SAMPLE_FORMAT: i64 = 2;
/// The format of the stores from before the checksum, which go on being written in it.
pub const UNCHECKED_FORMAT: i64 = 1;

/// Errors of a sample blob.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(
        "sample format {found} is newer than this build reads (up to {SAMPLE_FORMAT}): open the store with the selfcal that wrote it, or a newer one"
    )]
    Newer { found: i64 },
    #[error("sample format {found} is not a format selfcal has written")]
    Unknown { found: i64 },
    #[error(transparent)]
    Postcard(#[from] postcard::Error),
    #[error("the samples' checksum does not match: the blob is damaged")]
    Checksum,
    #[error("the blob is too short for its checksum ({0} bytes)")]
    Truncated(usize),
}

/// One sample as format 1 stores it, field for field in this order (postcard writes no
/// names: the order is the format).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleV1 {
    pub time: f64,
    pub joints: [f64; 7],
    pub torque: [f64; 7],
    pub external_torque: [f64; 7],
    pub force: [f64; 3],
    pub moment: [f64; 3],
    pub stiffness: [f64; 3],
    pub filtered_force: [f64; 3],
}

impl From<&Sample> for SampleV1 {
    fn from(sample: &Sample) -> Self {
        Self {
            time: sample.time,
            joints: sample.joints,
            torque: sample.torque,
            external_torque: sample.external_torque,
            force: sample.force,
            moment: sample.moment,
            stiffness: sample.stiffness,
            filtered_force: sample.filtered_force,
        }
    }
}

impl From<SampleV1> for Sample {
    fn from(record: SampleV1) -> Self {
        Self {
            time: record.time,
            joints: record.joints,
            torque: record.torque,
            external_torque: record.external_torque,
            force: record.force,
            moment: record.moment,
            stiffness: record.stiffness,
            filtered_force: record.filtered_force,
        }
    }
}

/// Checks that a store's `user_version` names a sample format this build reads.
pub fn check_format(found: i64) -> Result<(), RecordError> {
    match found {
        0 | UNCHECKED_FORMAT | SAMPLE_FORMAT => Ok(()),
        newer if newer > SAMPLE_FORMAT => Err(RecordError::Newer { found }),
        _ => Err(RecordError::Unknown { found }),
    }
}

/// `samples` in `format` (the store's).
pub fn encode(format: i64, samples: &[Sample]) -> Result<Vec<u8>, RecordError> {
    check_format(format)?;
    let records: Vec<SampleV1> = samples.iter().map(SampleV1::from).collect();
    let mut blob = postcard::to_allocvec(&records)?;
    if format == SAMPLE_FORMAT {
        let checksum = crc32fast::hash(&blob);
        blob.extend_from_slice(&checksum.to_le_bytes());
    }
    Ok(blob)
}

/// The postcard bytes of a blob of `format`, its checksum checked.
fn payload(format: i64, blob: &[u8]) -> Result<&[u8], RecordError> {
    check_format(format)?;
    if format != SAMPLE_FORMAT {
        return Ok(blob);
    }
    let Some(split) = blob.len().checked_sub(4) else {
        return Err(RecordError::Truncated(blob.len()));
    };
    let (payload, checksum) = blob.split_at(split);
    let mut expected = [0u8; 4];
    expected.copy_from_slice(checksum);
    if crc32fast::hash(payload) != u32::from_le_bytes(expected) {
        return Err(RecordError::Checksum);
    }
    Ok(payload)
}

/// A blob of a store whose `user_version` is `format` (checked by [`check_format`]).
pub fn decode(format: i64, blob: &[u8]) -> Result<Vec<Sample>, RecordError> {
    let records: Vec<SampleV1> = postcard::from_bytes(payload(format, blob)?)?;
    Ok(records.into_iter().map(Sample::from).collect())
}

/// Checks a blob without building its samples: the checksum where the format has one, a
/// full decode where it does not; `count` is the number of samples the store says it holds.
pub fn verify(format: i64, blob: &[u8], count: usize) -> Result<(), RecordError> {
    let decoded = if format == SAMPLE_FORMAT {
        let payload = payload(format, blob)?;
        // The sequence's length prefix, then fixed-size records.
        let (length, rest) = postcard::take_from_bytes::<u32>(payload)?;
        (rest.len() == length as usize * RECORD_BYTES).then_some(length as usize)
    } else {
        Some(decode(format, blob)?.len())
    };
    match decoded {
        Some(n) if n == count => Ok(()),
        _ => Err(RecordError::Checksum),
    }
}

/// Bytes of one [`SampleV1`] in postcard: 34 `f64`s, each written whole.
const RECORD_BYTES: usize = 34 * 8;

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Sample {
        Sample {
            time: 1.25,
            joints: [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7],
            torque: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
            external_torque: [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0, -7.0],
            force: [0.5, 1.5, 2.5],
            moment: [0.25, 0.75, 1.25],
            stiffness: [50.0, 50.0, 100.0],
            filtered_force: [0.125, 0.375, 0.625],
        }
    }

    /// Two samples as the stores written before the format had a version hold them (the
    /// loop's `Sample` serde derive then): the bytes of format 1.
    const FORMAT_1_TWO_SAMPLES: &str = concat!(
        "02000000000000f43f9a9999999999b93f9a9999999999c9bf333333333333d33f9a9999999999d9",
        "bf000000000000e03f333333333333e3bf666666666666e63f000000000000f03f00000000000000",
        "4000000000000008400000000000001040000000000000144000000000000018400000000000001c",
        "40000000000000f0bf00000000000000c000000000000008c000000000000010c000000000000014",
        "c000000000000018c00000000000001cc0000000000000e03f000000000000f83f00000000000004",
        "40000000000000d03f000000000000e83f000000000000f43f000000000000494000000000000049",
        "400000000000005940000000000000c03f000000000000d83f000000000000e43f000000000000f4",
        "3f9a9999999999b93f9a9999999999c9bf333333333333d33f9a9999999999d9bf000000000000e0",
        "3f333333333333e3bf666666666666e63f000000000000f03f000000000000004000000000000008",
        "400000000000001040000000000000144000000000000018400000000000001c40000000000000f0",
        "bf00000000000000c000000000000008c000000000000010c000000000000014c000000000000018",
        "c00000000000001cc0000000000000e03f000000000000f83f0000000000000440000000000000d0",
        "3f000000000000e83f000000000000f43f0000000000004940000000000000494000000000000059",
        "40000000000000c03f000000000000d83f000000000000e43f",
    );

    fn golden() -> Vec<u8> {
        (0..FORMAT_1_TWO_SAMPLES.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&FORMAT_1_TWO_SAMPLES[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn format_1_is_the_bytes_stores_have_always_held() {
        let samples = [sample(), sample()];
        assert_eq!(encode(UNCHECKED_FORMAT, &samples).unwrap(), golden());
        assert_eq!(decode(0, &golden()).unwrap(), samples);
        assert_eq!(decode(1, &golden()).unwrap(), samples);
        verify(1, &golden(), 2).unwrap();
        assert!(verify(1, &golden(), 3).is_err());
    }

    #[test]
    fn format_2_is_format_1_and_its_checksum_and_finds_any_damage() {
        let samples = [sample(), sample()];
        let blob = encode(SAMPLE_FORMAT, &samples).unwrap();
        assert_eq!(blob[..blob.len() - 4], golden()[..]);
        assert_eq!(decode(SAMPLE_FORMAT, &blob).unwrap(), samples);
        verify(SAMPLE_FORMAT, &blob, 2).unwrap();
        assert!(verify(SAMPLE_FORMAT, &blob, 1).is_err());
        for byte in [0, 100, blob.len() - 1] {
            let mut damaged = blob.clone();
            damaged[byte] ^= 0x10;
            assert!(matches!(
                decode(SAMPLE_FORMAT, &damaged),
                Err(RecordError::Checksum)
            ));
            assert!(verify(SAMPLE_FORMAT, &damaged, 2).is_err());
        }
        assert!(matches!(
            decode(SAMPLE_FORMAT, &blob[..3]),
            Err(RecordError::Truncated(3))
        ));
        assert!(decode(SAMPLE_FORMAT, &blob[..blob.len() - 9]).is_err());
    }

    #[test]
    fn a_newer_or_unknown_format_is_refused_not_misread() {
        let newer = decode(SAMPLE_FORMAT + 1, &golden()).unwrap_err();
        assert!(matches!(newer, RecordError::Newer { found: 3 }), "{newer}");
        assert!(
            newer.to_string().contains("newer than this build"),
            "{newer}"
        );
        let unknown = decode(-3, &golden()).unwrap_err();
        assert!(
            matches!(unknown, RecordError::Unknown { found: -3 }),
            "{unknown}"
        );
    }

    #[test]
    fn a_truncated_blob_is_an_error() {
        let blob = golden();
        assert!(matches!(
            decode(1, &blob[..blob.len() - 3]),
            Err(RecordError::Postcard(_))
        ));
    }
}
