//! The UDP protocol's decoder on arbitrary bytes: it must never panic, and whatever it
//! accepts must survive an encode and decode unchanged.
//!
//! `cargo +nightly fuzz run decode` (from the repository root; `cargo install cargo-fuzz`).
#![no_main]

use libfuzzer_sys::fuzz_target;
use selfcal::wire::{MAX_DATAGRAM, decode, encode};

fuzz_target!(|data: &[u8]| {
    if let Ok(message) = decode(data) {
        let mut buffer = [0u8; MAX_DATAGRAM];
        let length = encode(&message, &mut buffer).expect("a decoded message fits");
        assert_eq!(decode(&buffer[..length]), Ok(message));
    }
});
