//! Quoting user input in messages: a value that comes back in an error is cut to a length a
//! terminal and a log line can hold, so a 50 MB string does not become a 50 MB error.

/// Longest excerpt of an input quoted in a message [characters].
pub const EXCERPT_CHARS: usize = 80;

/// `text` as a message quotes it: whole if short, else its first [`EXCERPT_CHARS`]
/// characters and how long it was.
pub fn excerpt(text: &str) -> String {
    let mut chars = text.char_indices();
    match chars.nth(EXCERPT_CHARS) {
        None => text.to_owned(),
        Some((cut, _)) => format!("{}... ({} characters)", &text[..cut], text.chars().count()),
    }
}

/// Longest message built around user input [characters].
pub const MESSAGE_CHARS: usize = 400;

/// A message that may quote user input (a parser's, a library's): each quoted part (between
/// `"` or backticks) cut to an [`excerpt`], and the whole to [`MESSAGE_CHARS`].
pub fn bounded_message(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(MESSAGE_CHARS + 40));
    let mut rest = message;
    while let Some(open) = rest.find(['"', '`']) {
        let quote = rest[open..].chars().next().unwrap_or('"');
        out.push_str(&rest[..=open]);
        let inside = &rest[open + 1..];
        let Some(close) = inside.find(quote) else {
            rest = inside;
            out.push_str(&excerpt(rest));
            rest = "";
            break;
        };
        out.push_str(&excerpt(&inside[..close]));
        out.push(quote);
        rest = &inside[close + 1..];
    }
    out.push_str(rest);
    match out.char_indices().nth(MESSAGE_CHARS) {
        None => out,
        Some((cut, _)) => format!("{}... ({} characters)", &out[..cut], out.chars().count()),
    }
}

/// Two numbers printed with the fewest decimals (1 to 6) that tell them apart, so a message
/// never says "170.0 beyond its 170.0" of values that differ.
pub fn distinct(a: f64, b: f64) -> (String, String) {
    for decimals in 1..6 {
        let (x, y) = (format!("{a:.decimals$}"), format!("{b:.decimals$}"));
        if x != y {
            return (x, y);
        }
    }
    (format!("{a:.6}"), format!("{b:.6}"))
}

/// `time` in UTC as ISO 8601 to the second (`2026-12-18T02:30:05Z`), for status lines and
/// records; a time before 1970 prints as 1970.
pub fn utc_timestamp(time: std::time::SystemTime) -> String {
    let seconds = time
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, of_day) = (seconds / 86_400, seconds % 86_400);
    let (year, month, day) = civil_from_days(days);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        of_day / 3600,
        of_day / 60 % 60,
        of_day % 60
    )
}

/// The instant a [`utc_timestamp`] names (`2026-12-18T02:30:05Z`), or one written as Rust's
/// `SystemTime { tv_sec: 1798166405, tv_nsec: 0 }` (the store's form before ISO 8601); `None`
/// for anything else.
pub fn parse_utc_timestamp(text: &str) -> Option<std::time::SystemTime> {
    use std::time::{Duration, UNIX_EPOCH};
    let text = text.trim();
    if let Some(rest) = text.strip_prefix("SystemTime { tv_sec: ") {
        let (seconds, rest) = rest.split_once(", tv_nsec: ")?;
        let nanos = rest.strip_suffix(" }")?;
        let nanos: u32 = nanos.parse().ok().filter(|n| *n < 1_000_000_000)?;
        return Some(UNIX_EPOCH + Duration::new(seconds.parse().ok()?, nanos));
    }
    let (date, time) = text.strip_suffix('Z')?.split_once('T')?;
    let mut date = date.splitn(3, '-').map(|p| p.parse::<u64>().ok());
    let (year, month, day) = (date.next()??, date.next()??, date.next()??);
    let mut time = time.splitn(3, ':').map(|p| p.parse::<u64>().ok());
    let (hour, minute, second) = (time.next()??, time.next()??, time.next()??);
    let valid = year >= 1970
        && (1..=12).contains(&month)
        && (1..=31).contains(&day)
        && hour < 24
        && minute < 60
        && second < 60;
    if !valid {
        return None;
    }
    let days = days_from_civil(year, month, day);
    // A day past its month's end (31 April) comes back as another date: not a date.
    if civil_from_days(days) != (year, month, day) {
        return None;
    }
    Some(UNIX_EPOCH + Duration::from_secs(days * 86_400 + hour * 3600 + minute * 60 + second))
}

/// Days from 1970-01-01 to a date on or after it: [`civil_from_days`] undone.
fn days_from_civil(year: u64, month: u64, day: u64) -> u64 {
    let year = if month <= 2 { year - 1 } else { year };
    let era = year / 400;
    let year_of_era = year % 400;
    let month_from_march = (month + 9) % 12;
    let day_of_year = (153 * month_from_march + 2) / 5 + day - 1;
    let day_of_era = year_of_era * 365 + year_of_era / 4 - year_of_era / 100 + day_of_year;
    era * 146_097 + day_of_era - 719_468
}

/// The proleptic Gregorian date of a day count since 1970-01-01: eras of 400 years (146,097
/// days), each year counted from 1 March so the leap day is the year's last.
fn civil_from_days(days: u64) -> (u64, u64, u64) {
    let shifted = days + 719_468; // days from 0000-03-01 to 1970-01-01
    let era = shifted / 146_097;
    let day_of_era = shifted % 146_097;
    let year_of_era =
        (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let month_from_march = (5 * day_of_year + 2) / 153;
    let day = day_of_year - (153 * month_from_march + 2) / 5 + 1;
    let month = if month_from_march < 10 {
        month_from_march + 3
    } else {
        month_from_march - 9
    };
    let year = era * 400 + year_of_era + u64::from(month <= 2);
    (year, month, day)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_that_differ_print_differently() {
        assert_eq!(distinct(172.5, 170.0), ("172.5".into(), "170.0".into()));
        assert_eq!(distinct(170.04, 170.0), ("170.04".into(), "170.00".into()));
        assert_eq!(
            distinct(-170.0001, -170.0),
            ("-170.0001".into(), "-170.0000".into())
        );
        assert_eq!(distinct(5.0, 5.0), ("5.000000".into(), "5.000000".into()));
    }

    #[test]
    fn utc_timestamps_of_known_instants() {
        use std::time::{Duration, UNIX_EPOCH};
        let at = |s| utc_timestamp(UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(951_868_799), "2000-02-29T23:59:59Z");
        assert_eq!(at(1_798_166_405), "2026-12-25T02:40:05Z");
        assert_eq!(at(4_107_542_400), "2100-03-01T00:00:00Z");
        assert_eq!(at(1_709_164_800), "2024-02-29T00:00:00Z");
    }

    #[test]
    fn timestamps_read_back_and_bad_ones_are_refused() {
        use std::time::{Duration, UNIX_EPOCH};
        for seconds in [0, 951_782_400, 1_798_166_405, 4_107_542_399, 86_399] {
            let time = UNIX_EPOCH + Duration::from_secs(seconds);
            assert_eq!(parse_utc_timestamp(&utc_timestamp(time)), Some(time));
        }
        assert_eq!(
            parse_utc_timestamp("SystemTime { tv_sec: 1798166405, tv_nsec: 250000000 }"),
            Some(UNIX_EPOCH + Duration::new(1_798_166_405, 250_000_000))
        );
        for bad in [
            "",
            "2026-04-31T00:00:00Z",
            "2026-13-01T00:00:00Z",
            "2026-12-18T24:00:00Z",
            "2026-12-18T02:30:05",
            "1969-12-31T23:59:59Z",
            "SystemTime { tv_sec: x, tv_nsec: 0 }",
        ] {
            assert_eq!(parse_utc_timestamp(bad), None, "{bad}");
        }
    }

    #[test]
    fn every_day_of_four_centuries_follows_the_last() {
        let mut previous = civil_from_days(0);
        assert_eq!(previous, (1970, 1, 1));
        for days in 1..146_097 * 2 {
            let (year, month, day) = civil_from_days(days);
            let next_day = (previous.0, previous.1, previous.2 + 1);
            let next_month = (previous.0, previous.1 + 1, 1);
            let next_year = (previous.0 + 1, 1, 1);
            assert!(
                (year, month, day) == next_day
                    || (day == 1 && (year, month, day) == next_month)
                    || (month == 1 && day == 1 && (year, month, day) == next_year),
                "{previous:?} -> {:?}",
                (year, month, day)
            );
            let leap = (year % 4 == 0 && year % 100 != 0) || year % 400 == 0;
            let length = [
                31,
                if leap { 29 } else { 28 },
                31,
                30,
                31,
                30,
                31,
                31,
                30,
                31,
                30,
                31,
            ];
            assert!(day >= 1 && day <= length[month as usize - 1]);
            assert_eq!(days_from_civil(year, month, day), days);
            previous = (year, month, day);
        }
    }

    #[test]
    fn a_message_quoting_a_huge_value_is_bounded() {
        let value = "v".repeat(50_000_000 / 1000);
        let message = format!("invalid type: string \"{value}\", expected f64");
        let bounded = bounded_message(&message);
        assert!(
            bounded.starts_with("invalid type: string \"vvv"),
            "{bounded}"
        );
        assert!(
            bounded.ends_with("(50000 characters)\", expected f64"),
            "{bounded}"
        );
        assert!(bounded.len() < 200, "{bounded}");
        assert_eq!(bounded_message("key `a` is `b`"), "key `a` is `b`");
        let unclosed = format!("bad `{value}");
        assert!(bounded_message(&unclosed).len() < 150);
        let long_plain = "word ".repeat(1000);
        assert!(bounded_message(&long_plain).chars().count() < MESSAGE_CHARS + 30);
    }

    #[test]
    fn a_long_input_is_cut_on_a_character_boundary_and_says_its_length() {
        assert_eq!(excerpt("short"), "short");
        let exact = "x".repeat(EXCERPT_CHARS);
        assert_eq!(excerpt(&exact), exact);
        let long = "é".repeat(50_000);
        let quoted = excerpt(&long);
        assert!(quoted.starts_with(&"é".repeat(EXCERPT_CHARS)), "{quoted}");
        assert!(quoted.ends_with("... (50000 characters)"), "{quoted}");
        assert!(quoted.chars().count() < EXCERPT_CHARS + 30);
    }
}
