//! The decoder past its checksum: arbitrary bytes with a correct CRC-32 appended, so every
//! input reaches the message decoding and the field checks. Never a panic; whatever is
//! accepted survives an encode and decode unchanged.
//!
//! `cargo +nightly fuzz run decode_body`
#![no_main]

use libfuzzer_sys::fuzz_target;
use selfcal::wire::{MAX_DATAGRAM, decode, encode};

fuzz_target!(|body: &[u8]| {
    let mut datagram = body.to_vec();
    datagram.extend_from_slice(&crc32fast::hash(body).to_le_bytes());
    if let Ok(message) = decode(&datagram) {
        let mut buffer = [0u8; MAX_DATAGRAM];
        let length = encode(&message, &mut buffer).expect("a decoded message fits");
        assert_eq!(decode(&buffer[..length]), Ok(message));
    }
});
