//! Where the daemon's and the command line's `tracing` events go: stderr, filtered by `--log`
//! or `RUST_LOG` (default: selfcal's info and above, every other crate's warnings), as text
//! lines with a UTC timestamp and a level on a terminal, or as journald's priority-prefixed
//! lines under systemd.
//!
//! Under systemd, stderr is a journal stream (`JOURNAL_STREAM` names it) and journald reads a
//! leading `<N>` on each line as its syslog priority (`SyslogLevelPrefix=`, on by default), so
//! `journalctl -p warning` shows the warnings and errors; the journal stamps the time itself.
//! This needs no socket of its own and no system library, and the same lines work under any
//! supervisor that understands the prefix.
//!
//! The real-time thread never logs: it hands its events to the supervisor, which logs them.

use std::fmt;

use tracing::{Level, Subscriber};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, FormattedFields};
use tracing_subscriber::registry::LookupSpan;

/// What the log shows when neither `--log` nor `RUST_LOG` says.
pub const DEFAULT_FILTER: &str = "selfcal=info,warn";

/// How log lines are written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LogFormat {
    /// `journal` when stderr is the systemd journal's stream, `text` otherwise.
    #[default]
    Auto,
    /// A UTC timestamp, the level, the spans, the message.
    Text,
    /// `<priority>` (syslog: 3 error, 4 warning, 6 info, 7 debug), the spans, the message.
    Journal,
}

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error(
        "`{directives}` is not a log filter ({reason}); write e.g. `info`, `selfcal=debug,warn`"
    )]
    Filter { directives: String, reason: String },
    #[error("a logger is already installed")]
    AlreadySet,
}

/// The filter's text: the `--log` flag, else `RUST_LOG`, else [`DEFAULT_FILTER`].
pub fn filter_directives(flag: Option<&str>, environment: Option<&str>) -> String {
    flag.or(environment.filter(|e| !e.trim().is_empty()))
        .unwrap_or(DEFAULT_FILTER)
        .to_owned()
}

/// Installs the process's logger; once per process. A bad `--log` is an error; a bad
/// `RUST_LOG`, set for some other program perhaps, is said once and the default used.
pub fn init(flag: Option<&str>, format: LogFormat) -> Result<(), LogError> {
    let environment = std::env::var("RUST_LOG").ok();
    let directives = filter_directives(flag, environment.as_deref());
    let filter = match EnvFilter::try_new(&directives) {
        Ok(filter) => filter,
        Err(e) if flag.is_none() => {
            eprintln!(
                "warning: RUST_LOG `{}` is not a log filter ({e}); logging {DEFAULT_FILTER}",
                crate::text::excerpt(&directives)
            );
            EnvFilter::new(DEFAULT_FILTER)
        }
        Err(e) => {
            return Err(LogError::Filter {
                directives: crate::text::excerpt(&directives),
                reason: e.to_string(),
            });
        }
    };
    let format = match format {
        LogFormat::Auto if stderr_is_journal() => LogFormat::Journal,
        LogFormat::Auto => LogFormat::Text,
        chosen => chosen,
    };
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let installed = match format {
        LogFormat::Journal => builder.event_format(JournalLine).try_init(),
        _ => builder.with_target(false).try_init(),
    };
    installed.map_err(|_| LogError::AlreadySet)
}

/// Whether stderr is the stream `JOURNAL_STREAM` names (`<device>:<inode>`, systemd.exec(5)):
/// a child whose stderr was redirected elsewhere inherits the variable, so the name alone is
/// not enough.
fn stderr_is_journal() -> bool {
    use std::os::unix::fs::MetadataExt;
    let Ok(named) = std::env::var("JOURNAL_STREAM") else {
        return false;
    };
    let Ok(stderr) = std::fs::metadata("/proc/self/fd/2") else {
        return false;
    };
    named == format!("{}:{}", stderr.dev(), stderr.ino())
}

/// The syslog priority journald gives a line.
pub fn priority(level: Level) -> u8 {
    match level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

/// One journal line: `<priority>`, the spans from the outermost (`campaign{name=...}:`), the
/// message and its fields.
struct JournalLine;

impl<S, N> FormatEvent<S, N> for JournalLine
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        context: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &tracing::Event<'_>,
    ) -> fmt::Result {
        write!(writer, "<{}>", priority(*event.metadata().level()))?;
        if let Some(scope) = context.event_scope() {
            for span in scope.from_root() {
                write!(writer, "{}", span.name())?;
                if let Some(fields) = span.extensions().get::<FormattedFields<N>>()
                    && !fields.is_empty()
                {
                    write!(writer, "{{{fields}}}")?;
                }
                write!(writer, ": ")?;
            }
        }
        context
            .field_format()
            .format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flag_wins_over_the_environment_and_an_empty_environment_means_the_default() {
        assert_eq!(filter_directives(Some("debug"), Some("warn")), "debug");
        assert_eq!(filter_directives(None, Some("warn")), "warn");
        assert_eq!(filter_directives(None, Some("  ")), DEFAULT_FILTER);
        assert_eq!(filter_directives(None, None), DEFAULT_FILTER);
    }

    #[test]
    fn levels_map_to_the_syslog_priorities_journald_reads() {
        assert_eq!(priority(Level::ERROR), 3);
        assert_eq!(priority(Level::WARN), 4);
        assert_eq!(priority(Level::INFO), 6);
        assert_eq!(priority(Level::DEBUG), 7);
    }

    #[test]
    fn a_bad_filter_is_refused_with_an_example() {
        let error = init(Some("selfcal=loud"), LogFormat::Text).unwrap_err();
        assert!(error.to_string().contains("is not a log filter"), "{error}");
    }
}
