//! Writes valid datagrams of both messages as the fuzzer's seed corpus:
//!
//! ```text
//! cargo run --release --example wire_seeds -- fuzz/corpus/decode
//! cargo +nightly fuzz run decode -- -max_total_time=600
//! ```

use std::time::Duration;

use selfcal::hal::{Command, CommandMode, RobotState};
use selfcal::wire::{CommandMessage, Header, MAX_DATAGRAM, Message, Monitoring, Payload, encode};

fn main() -> std::io::Result<()> {
    let folder = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fuzz/corpus/decode".into());
    std::fs::create_dir_all(&folder)?;
    let state = RobotState {
        time: 12.5,
        ..RobotState::default()
    };
    let command = Command {
        mode: CommandMode::CartesianImpedance,
        ..Command::default()
    };
    let payloads = [
        Payload::Monitoring(Monitoring::of(&state)),
        Payload::Command(CommandMessage::of(&command)),
        Payload::Command(CommandMessage::of(&Command::default())),
    ];
    let mut buffer = [0u8; MAX_DATAGRAM];
    for (i, payload) in payloads.into_iter().enumerate() {
        let message = Message {
            header: Header::new(i as u32 + 1, i as u32, Duration::new(3, 500)),
            payload,
        };
        let length = encode(&message, &mut buffer).map_err(std::io::Error::other)?;
        std::fs::write(format!("{folder}/seed{i}"), &buffer[..length])?;
    }
    Ok(())
}
