//! The KUKA FRI client's decoder on arbitrary bytes: it must never panic, and where it and
//! prost's decoder of the same .proto (an independent implementation) both accept the bytes,
//! they read the same header and measured joints. (Ours accepts some that prost refuses: it
//! does not read the I/O values' and transformations' names, whose UTF-8 prost checks.) 2.7's
//! frame is checked on the same bytes.
//!
//! `cargo +nightly fuzz run kuka_fri` (from the repository root; `cargo install cargo-fuzz`).
#![no_main]

use libfuzzer_sys::fuzz_target;
use prost::Message;
use selfcal::hal::kuka_fri::generated::FriMonitoringMessage;
use selfcal::hal::kuka_fri::{FriVersion, messages};

fuzz_target!(|data: &[u8]| {
    let _ = messages::unframe(data, FriVersion::V2_7);
    if let (Ok(ours), Ok(theirs)) = (
        messages::decode_monitoring(data),
        FriMonitoringMessage::decode(data),
    ) {
        assert_eq!(ours.header.sequence_counter, theirs.header.sequence_counter);
        assert_eq!(
            ours.header.reflected_sequence_counter,
            theirs.header.reflected_sequence_counter
        );
        let our_joints = ours
            .monitor_data
            .and_then(|d| d.measured_joint_position)
            .map(|v| v.as_slice().iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        let their_joints = theirs
            .monitor_data
            .and_then(|d| d.measured_joint_position)
            .map(|v| v.value.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
        assert_eq!(our_joints, their_joints);
    }
});
