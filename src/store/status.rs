//! The words the store writes into its text columns, as types.
//!
//! Each status is an enum with one spelling on disk: the text a store has always held, so
//! stores written before these types existed open unchanged, and a word the store does not
//! know is an error that names it rather than a pose silently counted as neither recorded nor
//! skipped. SQL that filters on a status takes the word from here too (`Status::as_str`).

use rusqlite::types::{FromSql, FromSqlError, FromSqlResult, ToSql, ToSqlOutput, ValueRef};

/// Declares a text-stored enum: its on-disk words, `as_str`, `Display`, `FromStr` and the
/// SQLite conversions.
macro_rules! stored_as_text {
    ($(#[$meta:meta])* $name:ident { $($(#[$variant_meta:meta])* $variant:ident = $text:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $name {
            $($(#[$variant_meta])* $variant),+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The word the store holds.
            pub const fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = UnknownWord;

            fn from_str(text: &str) -> Result<Self, UnknownWord> {
                match text {
                    $($text => Ok($name::$variant),)+
                    _ => Err(UnknownWord {
                        what: stringify!($name),
                        word: text.to_owned(),
                    }),
                }
            }
        }

        impl ToSql for $name {
            fn to_sql(&self) -> rusqlite::Result<ToSqlOutput<'_>> {
                Ok(ToSqlOutput::from(self.as_str()))
            }
        }

        impl FromSql for $name {
            fn column_result(value: ValueRef<'_>) -> FromSqlResult<Self> {
                let text = value.as_str()?;
                text.parse()
                    .map_err(|unknown: UnknownWord| FromSqlError::Other(Box::new(unknown)))
            }
        }
    };
}

/// A word in a status column that this version does not know.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} {word:?}")]
pub struct UnknownWord {
    pub what: &'static str,
    pub word: String,
}

stored_as_text! {
    /// Where a planned pose is.
    PoseStatus {
        /// Planned, not yet finished.
        Pending = "pending",
        /// Its samples and summary are stored.
        Recorded = "recorded",
        /// Given up, with the reason beside it.
        Skipped = "skipped",
    }
}

impl PoseStatus {
    /// Recorded or skipped: a resumed campaign does not repeat it.
    pub fn is_finished(self) -> bool {
        matches!(self, PoseStatus::Recorded | PoseStatus::Skipped)
    }
}

stored_as_text! {
    /// Where a sphere is.
    SphereStatus {
        /// Not begun.
        Pending = "pending",
        /// Its approach has begun and it has poses left.
        Running = "running",
        /// Every pose of it finished.
        Done = "done",
        /// Given up, with the reason beside it.
        Skipped = "skipped",
    }
}

stored_as_text! {
    /// The campaign as a whole.
    CampaignStatus {
        /// Begun and not ended (or ended by a kill: the same to a resume).
        Running = "running",
        /// Every sphere finished.
        Complete = "complete",
        /// Stopped on request, decoupled and at home; it can be resumed.
        Aborted = "aborted",
    }
}

stored_as_text! {
    /// What an event of the log records.
    EventKind {
        /// A motion started, with its stiffness: the schedule of Algorithm 2, for the record.
        Motion = "motion",
        /// The contact force was reached.
        Trigger = "trigger",
        /// A step failed.
        Fault = "fault",
        /// An abort was requested.
        Abort = "abort",
        /// The robot link (or its commanding session) was lost and waited for, with how long.
        Link = "link",
        /// The campaign was resumed, with how its last run had ended.
        Resume = "resume",
        /// The daemon stopped, with the link's last word and the loop's counts.
        ServiceStop = "service-stop",
        /// The coupling released and seated again before a pose that no coupled move reaches
        /// from where the sweep was without passing a joint limit, with the pose.
        Recouple = "recouple",
    }
}

stored_as_text! {
    /// Which motion a stored stream of samples comes from.
    StreamKind {
        /// The move until the trigger force.
        Contact = "contact",
        /// The hold that seats the coupling.
        Settle = "settle",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_word_reads_back_as_itself() {
        for status in PoseStatus::ALL {
            assert_eq!(status.as_str().parse::<PoseStatus>(), Ok(*status));
        }
        for status in SphereStatus::ALL {
            assert_eq!(status.as_str().parse::<SphereStatus>(), Ok(*status));
        }
        for status in CampaignStatus::ALL {
            assert_eq!(status.as_str().parse::<CampaignStatus>(), Ok(*status));
        }
        for kind in EventKind::ALL {
            assert_eq!(kind.as_str().parse::<EventKind>(), Ok(*kind));
        }
        for kind in StreamKind::ALL {
            assert_eq!(kind.as_str().parse::<StreamKind>(), Ok(*kind));
        }
    }

    /// The words are the store's format: a store written by an earlier version holds these.
    #[test]
    fn the_words_are_the_ones_stores_have_always_held() {
        let words: Vec<_> = PoseStatus::ALL.iter().map(|s| s.as_str()).collect();
        assert_eq!(words, ["pending", "recorded", "skipped"]);
        let words: Vec<_> = SphereStatus::ALL.iter().map(|s| s.as_str()).collect();
        assert_eq!(words, ["pending", "running", "done", "skipped"]);
        let words: Vec<_> = CampaignStatus::ALL.iter().map(|s| s.as_str()).collect();
        assert_eq!(words, ["running", "complete", "aborted"]);
        let words: Vec<_> = EventKind::ALL.iter().map(|s| s.as_str()).collect();
        // `link`, `resume` and `recouple` were added later; the others are as the first stores
        // hold them.
        assert_eq!(
            words,
            [
                "motion",
                "trigger",
                "fault",
                "abort",
                "link",
                "resume",
                "service-stop",
                "recouple"
            ]
        );
    }

    #[test]
    fn an_unknown_word_is_named() {
        let error = "half-done".parse::<PoseStatus>().unwrap_err();
        assert_eq!(error.to_string(), "unknown PoseStatus \"half-done\"");
    }
}
